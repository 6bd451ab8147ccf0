"""Bad input through the panel's operators: each gets a clear message and changes nothing.

An operator that reports an error raises RuntimeError from bpy.ops (with the message); every test
compares bpy.data, every object's NLA and the results list before and after.
"""

import os
import shutil

import pytest

bpy = pytest.importorskip("bpy")

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def small_library(cmu, tmp_path_factory):
    """Three real clips (two walks, one salsa) linked into a temporary library folder."""
    root = tmp_path_factory.mktemp("small_library")
    for subject, clips in (("35", ("35_01", "35_02")), ("60", ("60_01",))):
        folder = root / subject
        folder.mkdir()
        os.symlink(cmu / "asfamc" / subject / f"{subject}.asf", folder / f"{subject}.asf")
        for clip in clips:
            os.symlink(cmu / "asfamc" / subject / f"{clip}.amc", folder / f"{clip}.amc")
    return root


@pytest.fixture(scope="module")
def small_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("small_cache")


def fresh(library, cache):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path = str(library)
    settings.cache_path = str(cache)
    settings.technique = "features"
    return settings


def searched_from_35_01(library, cache, amc_path):
    """(settings, the query armature, the results armature) after Build Index and a top-2 Find
    Similar from an imported 35_01's action."""
    settings = fresh(library, cache)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    arm = import_clip(amc_path("35_01"))
    settings.query_source = "ACTION"
    settings.top_k = 2
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    return settings, arm, settings.results_object


def snapshot():
    """Names in every data collection, each object's NLA, the results list."""
    data = {}
    for attr in ("objects", "actions", "armatures", "collections", "meshes", "scenes"):
        data[attr] = sorted(i.name for i in getattr(bpy.data, attr))
    nla = {}
    for obj in bpy.data.objects:
        adt = obj.animation_data
        if adt is not None:
            nla[obj.name] = (adt.action.name if adt.action else None,
                             [(t.name, t.mute, t.is_solo, [(s.name, s.frame_start, s.frame_end, s.action_frame_start,
                                                            s.action_frame_end) for s in t.strips])
                              for t in adt.nla_tracks])
    s = bpy.context.scene.motion_index
    results = [(r.clip, r.start, r.end, r.track_name) for r in s.results]
    return data, nla, results, s.results_object.name if s.results_object else None


def import_clip(amc):
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.asf_amc(filepath=str(amc)) == {"FINISHED"}
    (obj,) = [o for o in bpy.data.objects if o not in before]
    return obj


def fails(op, match, **kw):
    before = snapshot()
    with pytest.raises(RuntimeError, match=match):
        op(**kw)
    assert snapshot() == before


def test_library_folder_missing(registered, tmp_path):
    settings = fresh(tmp_path / "no such folder", tmp_path / "cache")
    fails(bpy.ops.motion_index.build_index, "Library folder not found: .*no such folder")
    settings.query_source = "CLIP"
    settings.query_clip = "35_01"
    fails(bpy.ops.motion_index.search, "Library folder not found")
    assert not (tmp_path / "cache").exists()


def test_library_folder_empty_or_unset(registered, tmp_path):
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    (empty / "notes.txt").write_text("no motions here")
    settings = fresh(empty, tmp_path / "cache")
    fails(bpy.ops.motion_index.build_index, r"No \.amc or \.bvh files found under .*empty")
    assert not (tmp_path / "cache").exists()  # nothing written for an empty folder
    settings.library_path = ""
    assert not bpy.ops.motion_index.build_index.poll()


def test_library_of_broken_files(registered, cmu, tmp_path):
    lib = tmp_path / "broken" / "07"
    lib.mkdir(parents=True)
    shutil.copy(cmu / "asfamc" / "07" / "07.asf", lib)
    shutil.copy(cmu / "broken" / "07_12_truncated.amc", lib)
    (lib / "07_99.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 banana 0 0 0\n")
    fresh(lib.parent, tmp_path / "cache")
    before = snapshot()
    with pytest.raises(RuntimeError) as e:
        bpy.ops.motion_index.build_index()
    msg = str(e.value)
    assert "No clip could be indexed" in msg
    assert "07_12_truncated.amc:" in msg and "07_99.amc:" in msg  # file:line for each
    assert "truncated" in msg
    assert snapshot() == before
    # an AMC without its skeleton beside it: named, nothing built
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(cmu / "broken" / "64_golf_01_last_frame_partial.amc", lonely)
    fresh(lonely, tmp_path / "cache2")
    fails(bpy.ops.motion_index.build_index, "64_golf_01_last_frame_partial.amc.*no skeleton found")


def test_search_before_any_index(registered, cmu, amc_path, tmp_path):
    settings = fresh(cmu / "asfamc", tmp_path / "empty cache")
    import_clip(amc_path("35_01"))
    settings.query_source = "ACTION"
    fails(bpy.ops.motion_index.search, "No features index of .* yet: press Build Index first")
    assert settings.results_object is None and not len(settings.results)
    assert not (tmp_path / "empty cache").exists()


def test_strip_without_cmu_bones(registered, small_library, small_cache, amc_path):
    settings = fresh(small_library, small_cache)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    arm = import_clip(amc_path("35_01"))
    # an action that animates no CMU bone: object location and a bone the skeleton lacks
    from motion_index.operators import anim_compat as ac
    action, slot, bag = ac.new_action(bpy.data, "not a mocap action")
    ac.add_fcurve(bag, "location", 0, [1, 50], [0.0, 1.0])
    ac.add_fcurve(bag, 'pose.bones["tail"].location', 2, [1, 50], [0.0, 1.0])
    adt = arm.animation_data
    track = adt.nla_tracks.new()
    strip = track.strips.new("odd", 1, action)
    strip.select = True
    settings.query_source = "STRIP"
    fails(bpy.ops.motion_index.search, "animates none of the CMU bones")

    # a strip-less armature, and an armature that was not imported from an ASF
    strip.select = False
    fails(bpy.ops.motion_index.search, "Select an NLA strip")
    data = bpy.data.armatures.new("plain")
    plain = bpy.data.objects.new("plain", data)
    bpy.context.scene.collection.objects.link(plain)
    bpy.context.view_layer.objects.active = plain
    plain.animation_data_create().action = action
    settings.query_source = "ACTION"
    fails(bpy.ops.motion_index.search, "was not imported from an ASF skeleton")

    # a library clip that is not there, or a range outside the clip
    settings.query_source = "CLIP"
    settings.query_clip = "99_99"
    fails(bpy.ops.motion_index.search, "clip 99_99 is not in the library")
    settings.query_clip = "35_01"
    settings.query_start, settings.query_end = 300, 9000
    fails(bpy.ops.motion_index.search, "outside clip 35_01")


def test_result_operators_need_results(registered, small_library, small_cache, amc_path):
    settings = fresh(small_library, small_cache)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    for op in (bpy.ops.motion_index.preview, bpy.ops.motion_index.splice, bpy.ops.motion_index.stop_preview,
               bpy.ops.motion_index.import_result, bpy.ops.motion_index.clear_results,
               bpy.ops.motion_index.cancel_build):
        assert not op.poll(), op
    arm = import_clip(amc_path("35_01"))
    settings.query_source = "ACTION"
    settings.top_k = 2
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert len(settings.results) == 2 and settings.results_index == -1
    fails(bpy.ops.motion_index.preview, "No result number 8", index=7)
    fails(bpy.ops.motion_index.splice, "Choose a result", index=-1)
    # splicing onto the results armature is refused
    settings.splice_target = settings.results_object
    fails(bpy.ops.motion_index.splice, "results armature", index=0)
    # a result whose track was deleted by the user
    settings.splice_target = arm
    res = settings.results_object
    res.animation_data.nla_tracks.remove(res.animation_data.nla_tracks[settings.results[1].track_name])
    fails(bpy.ops.motion_index.splice, "has no NLA track", index=1)
    fails(bpy.ops.motion_index.preview, "has no NLA track", index=1)
    # an upper-body splice keeps only the upper body's channels (and leaves the root alone)
    from motion_index.indexers.body_parts import PARTS
    from motion_index.operators import anim_compat as ac
    from motion_index.operators.root_motion import bone_of
    settings.splice_part = "upper"
    assert bpy.ops.motion_index.splice(index=0) == {"FINISHED"}
    spliced = arm.animation_data.nla_tracks[-1].strips[0].action
    bones = {bone_of(fc.data_path) for fc in ac.fcurves(spliced)}
    assert bones and bones <= set(PARTS["upper"]) and "root" not in bones
    # an unknown technique parameter value is reported by the technique
    settings.params_features.mode = "telepathy"
    fails(bpy.ops.motion_index.build_index, "features: mode must be exact, fuzzy or ranked")


def test_states_found_by_probing_the_panel(registered, small_library, small_cache, amc_path):
    """Tweak mode, a lost result action, a non-ASF target, a strip past Blender's frames, a query
    with NaN keys or far too long: each one clear message and no change (before: internal errors,
    a cleared results list, or a splice that turned the limbs wrongly)."""
    settings = fresh(small_library, small_cache)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    arm = import_clip(amc_path("35_01"))
    settings.query_source = "ACTION"
    settings.top_k = 2
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="POSE")
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert arm.mode == "POSE"   # the results armature was made in Object mode; the user's mode is back
    bpy.ops.object.mode_set(mode="OBJECT")
    res = settings.results_object
    # the user tabbed into a result strip: Find Similar leaves tweak mode and searches
    res.animation_data.nla_tracks[0].strips[0].select = True
    res.animation_data.use_tweak_mode = True
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.motion_index.search() == {"FINISHED"} and len(settings.results) == 2
    assert not res.animation_data.use_tweak_mode
    # splicing onto an armature in tweak mode: refused, nothing made
    settings.splice_target = arm
    arm.animation_data.action = None
    track = arm.animation_data.nla_tracks.new()
    track.strips.new("mine", 1, bpy.data.actions["35_01"]).select = True
    arm.animation_data.use_tweak_mode = True
    fails(bpy.ops.motion_index.splice, "tweak mode", index=0)
    arm.animation_data.use_tweak_mode = False
    # a target Blender's own importer or a hand made: another rest skeleton
    data = bpy.data.armatures.new("stick")
    stick = bpy.data.objects.new("stick", data)
    bpy.context.scene.collection.objects.link(stick)
    settings.splice_target = stick
    fails(bpy.ops.motion_index.splice, "was not imported from an ASF file", index=0)
    # past Blender's last frame
    settings.splice_target = arm
    bpy.context.scene.frame_current = 1048574
    fails(bpy.ops.motion_index.splice, "past Blender's last frame", index=0)
    bpy.context.scene.frame_current = 1
    # a result whose action was deleted
    strip = res.animation_data.nla_tracks[settings.results[1].track_name].strips[0]
    bpy.data.actions.remove(strip.action)
    fails(bpy.ops.motion_index.splice, "has lost its action", index=1)
    # a query with a NaN key, and one far too long
    from motion_index.operators import anim_compat as ac
    bpy.context.view_layer.objects.active = arm
    arm.animation_data.nla_tracks.remove(track)
    action = bpy.data.actions["35_01"]
    arm.animation_data.action = action
    fc = ac.find_fcurve(ac.fcurves(action, arm.animation_data.action_slot), 'pose.bones["lfemur"].rotation_quaternion', 1)
    fc.keyframe_points[5].co[1] = float("nan")
    fails(bpy.ops.motion_index.search, "not numbers")
    fc.keyframe_points[5].co[1] = 0.0
    settings.query_source = "STRIP"
    long = arm.animation_data.nla_tracks.new().strips.new("long", 1, action)
    long.action_frame_end = 1048000
    long.select = True
    fails(bpy.ops.motion_index.search, "a query may last 10 min")


def test_a_renamed_results_armature_keeps_its_results(registered, small_library, small_cache, amc_path):
    """The user renames the results armature: Preview, Stop Preview and Splice still find its
    tracks (they said 'The results armature is gone: search again'). A search from one of its
    strips does not make it the splice target (a splice onto it is refused)."""
    settings, arm, res = searched_from_35_01(small_library, small_cache, amc_path)
    res.name = "my results"
    assert bpy.ops.motion_index.preview(index=1) == {"FINISHED"}
    track = res.animation_data.nla_tracks[settings.results[1].track_name]
    assert track.is_solo
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert not track.is_solo
    settings.splice_target = arm
    assert bpy.ops.motion_index.splice(index=0) == {"FINISHED"}
    assert arm.animation_data.nla_tracks[-1].strips[0].action["source_path"].endswith(
        settings.results[0].clip + ".amc")
    # a query from a result strip
    settings.splice_target = None
    bpy.context.view_layer.objects.active = res
    settings.query_source = "STRIP"
    res.animation_data.nla_tracks[0].strips[0].select = True
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert settings.splice_target is None


def _keep_frames(path, n):
    """Cut an AMC file after frame n."""
    out = []
    for line in path.read_text(encoding="latin-1").splitlines(True):
        if line.strip().isdigit() and int(line.strip()) > n:
            break
        out.append(line)
    path.write_text("".join(out), encoding="latin-1")


def test_a_result_whose_file_changed_is_imported_again(registered, cmu, amc_path, tmp_path):
    """A library file replaced after a search (here cut to 50 frames) and indexed again: the next
    search places the file as it is now (before: the action imported from the old file was reused,
    406 frames under the new file's matched range). A file deleted since is not placed."""
    for subject, clips in (("35", ("35_02", "35_03")), ("07", ("07_01",))):
        (tmp_path / "lib" / subject).mkdir(parents=True)
        for name in (f"{subject}.asf",) + tuple(f"{c}.amc" for c in clips):
            shutil.copy(cmu / "asfamc" / subject / name, tmp_path / "lib" / subject / name)
    settings = fresh(tmp_path / "lib", tmp_path / "cache")
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    import_clip(amc_path("35_01"))
    settings.query_source = "ACTION"
    settings.top_k = 3

    def placed():
        res = settings.results_object
        return {r.clip: res.animation_data.nla_tracks[r.track_name].strips[0] for r in settings.results
                if r.track_name}

    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert placed()["35_02"].action["source_frames"] == 406
    _keep_frames(tmp_path / "lib" / "35" / "35_02.amc", 50)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    strip = placed()["35_02"]
    assert strip.action["source_frames"] == 50
    assert strip.action_frame_end <= strip.action.frame_range[1]
    # deleted after indexing: listed, not placed (before: placed from the action of the old file)
    os.remove(tmp_path / "lib" / "07" / "07_01.amc")
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert "07_01" in [r.clip for r in settings.results] and "07_01" not in placed()


def test_a_copy_of_the_results_armature_is_the_users(registered, small_library, small_cache, amc_path):
    """The user duplicates the results armature (Shift+D, and obj.copy()): the copies keep its mark
    and tracks but are the user's. Find Similar keeps their tracks and Clear Results keeps them (before:
    their tracks were removed and Clear Results deleted them); the real one, renamed, still holds the
    results, even with a copy given its old name."""
    settings, arm, res = searched_from_35_01(small_library, small_cache, amc_path)
    view_layer = bpy.context.view_layer
    bpy.ops.object.select_all(action="DESELECT")
    res.select_set(True)
    view_layer.objects.active = res
    assert bpy.ops.object.duplicate() == {"FINISHED"}
    shift_d = view_layer.objects.active
    copy = res.copy()
    bpy.context.scene.collection.objects.link(copy)
    assert shift_d not in (res, copy)

    def tracks(obj):
        return [(t.name, [(s.name, s.action.name if s.action else None) for s in t.strips])
                for t in obj.animation_data.nla_tracks]

    # the user's own tracks on the copies
    for obj in (shift_d, copy):
        obj.animation_data.nla_tracks.new().name = "mine"
    kept = {obj.name: tracks(obj) for obj in (shift_d, copy)}
    assert all(len(t) == 3 for t in kept.values())
    res.name = "my results"
    copy.name = "Motion Index Results"
    kept["Motion Index Results"] = kept.pop(next(n for n in kept if n != shift_d.name))
    bpy.ops.object.select_all(action="DESELECT")
    view_layer.objects.active = arm
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert settings.results_object == res and len(res.animation_data.nla_tracks) == 2
    assert {obj.name: tracks(obj) for obj in (shift_d, copy)} == kept
    # Preview plays the real results armature's track, not the copy's of the same name
    assert bpy.ops.motion_index.preview(index=0) == {"FINISHED"}
    assert res.animation_data.nla_tracks[settings.results[0].track_name].is_solo
    assert not any(t.is_solo for t in copy.animation_data.nla_tracks)
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert bpy.ops.motion_index.clear_results() == {"FINISHED"}
    assert "my results" not in bpy.data.objects
    assert {obj.name: tracks(obj) for obj in (shift_d, copy)} == kept


def root_at(action, frame):
    from motion_index.operators import anim_compat as ac
    fcs = ac.fcurves(action)
    return [ac.find_fcurve(fcs, 'pose.bones["root"].location', k).evaluate(frame) for k in range(3)]


def _strip_seconds(strip, fps):
    return (strip.frame_end - strip.frame_start) / fps


@pytest.mark.parametrize("new_fps", [60, 24])
def test_a_frame_rate_changed_after_the_search(registered, small_library, small_cache, amc_path, new_fps):
    """The scene's frame rate changed after Find Similar (30 to 60 or 24 frames/s): Preview and Splice
    play the matched frames in the time they take in the clip (before: the result strips stayed keyed
    at 30, so at 60 the spliced motion ran twice as fast)."""
    settings = fresh(small_library, small_cache)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    arm = import_clip(amc_path("35_01"))
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    settings.query_source = "ACTION"
    settings.top_k = 2
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    res = settings.results_object
    placed = [res.animation_data.nla_tracks[r.track_name].strips[0] for r in settings.results]
    at_30 = [(root_at(s.action, s.action_frame_start), root_at(s.action, s.action_frame_end)) for s in placed]
    scene.render.fps = new_fps
    for i, item in enumerate(settings.results):
        seconds = (item.end - item.start) / 120.0   # CMU clips are 120 frames/s
        assert seconds > 0.2
        assert bpy.ops.motion_index.preview(index=i) == {"FINISHED"}
        res = settings.results_object
        strip = res.animation_data.nla_tracks[settings.results[i].track_name].strips[0]
        assert _strip_seconds(strip, new_fps) == pytest.approx(seconds, abs=1.0 / new_fps)
        assert strip.action["frame_rate"] == new_fps
        # the same matched motion: the root where it was at the first and last matched frames
        ends = root_at(strip.action, strip.action_frame_start), root_at(strip.action, strip.action_frame_end)
        for got, want in zip(ends, at_30[i]):
            assert got == pytest.approx(want, abs=0.02)
        assert (scene.frame_preview_end - scene.frame_preview_start) / new_fps == pytest.approx(seconds, abs=2.0 / new_fps)
        assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
        settings.splice_target = arm
        scene.frame_current = 1 + 1000 * i
        assert bpy.ops.motion_index.splice(index=i) == {"FINISHED"}
        spliced = arm.animation_data.nla_tracks[-1].strips[0]
        assert _strip_seconds(spliced, new_fps) == pytest.approx(seconds, abs=1.0 / new_fps)
        assert spliced.scale == 1.0 and spliced.action["frame_rate"] == new_fps


def test_a_copy_of_the_previewed_armature_is_not_the_preview(registered, small_library, small_cache, amc_path):
    """The user duplicates the results armature during a preview (Shift+D, and obj.copy()) and renames
    the real one: Stop Preview puts the real one back and leaves the copies as they were copied
    (before: the copies kept the preview's mark, and Stop Preview put back a copy and left the real
    armature where the preview had moved it); no object keeps a preview mark."""
    from motion_index.operators.preview_state import PREVIEWED
    settings, arm, res = searched_from_35_01(small_library, small_cache, amc_path)
    matrix = lambda obj: [list(r) for r in obj.matrix_world]
    flags = lambda obj: [(t.name, t.mute, t.is_solo) for t in obj.animation_data.nla_tracks]
    placed, tracks = matrix(res), flags(res)
    assert bpy.ops.motion_index.preview(index=1) == {"FINISHED"}
    moved = matrix(res)
    assert moved != placed   # aligned to the query: the preview moved it
    view_layer = bpy.context.view_layer
    bpy.ops.object.select_all(action="DESELECT")
    res.select_set(True)
    view_layer.objects.active = res
    assert bpy.ops.object.duplicate() == {"FINISHED"}
    copies = [view_layer.objects.active, res.copy()]
    bpy.context.scene.collection.objects.link(copies[1])
    copied = [(matrix(c), flags(c)) for c in copies]
    assert all(c != res for c in copies) and copied[0] == copied[1] == (moved, flags(res))
    res.name = "zz renamed during the preview"
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert (matrix(res), flags(res)) == (placed, tracks)
    assert [(matrix(c), flags(c)) for c in copies] == copied
    # again with a copy given the real one's old name
    copies[1].name = "Motion Index Results"
    assert bpy.ops.motion_index.preview(index=1) == {"FINISHED"}
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert (matrix(res), flags(res)) == (placed, tracks)
    assert [(matrix(c), flags(c)) for c in copies] == copied
    assert not [o.name for o in bpy.data.objects if PREVIEWED in o]
    # a preview saved by an older version: no pointer, the armature marked; stopped all the same
    import json
    assert bpy.ops.motion_index.preview(index=1) == {"FINISHED"}
    state = json.loads(settings.preview_state)
    del state["pointer"]
    state["object"] = res.name
    settings.preview_state, settings.preview_object = json.dumps(state), None
    res[PREVIEWED] = copies[0][PREVIEWED] = True   # its copy kept the mark then
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert (matrix(res), flags(res)) == (placed, tracks)
    assert not [o.name for o in bpy.data.objects if PREVIEWED in o]
