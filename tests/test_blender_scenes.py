"""Scenes an animator has that the operators met badly (found by a probe of the Blender side):
a selection of linked files, data linked from another .blend, a splice refused during a preview,
the add-on disabled while a build runs. Each test compares with what the scene held before or
with what Blender itself keeps after a save and a reopen."""

import os

import pytest

bpy = pytest.importorskip("bpy")

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


def link_files(cmu, folder, subjects):
    """``folder`` holding symbolic links to the shared ASFs and AMCs: {subject: [clips]}."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for subject, clips in subjects.items():
        for name in [f"{subject}.asf"] + [f"{c}.amc" for c in clips]:
            os.symlink(cmu / "asfamc" / subject / name, folder / name)
            names.append(name)
    return names


def new_objects(before):
    return [o for o in bpy.data.objects if o not in before]


def actions_of(obj):
    adt = obj.animation_data
    names = {adt.action.name} if adt and adt.action else set()
    return names | {s.action.name for t in (adt.nla_tracks if adt else ()) for s in t.strips}


def test_two_subjects_selected_in_a_folder_of_links_give_one_armature_each(cmu, tmp_path):
    """35.asf, 35_01, 35_02, 07.asf and 07_01 selected together, all links to the shared files: two
    armatures, each with its clips (before: four, the two selected ASFs again as bare rest armatures,
    because each AMC's skeleton was found as the link's target, another path than the selected link)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    names = link_files(cmu, tmp_path / "links", {"35": ["35_01", "35_02"], "07": ["07_01"]})
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.asf_amc(directory=str(tmp_path / "links"),
                                       files=[{"name": n} for n in names]) == {"FINISHED"}
    made = new_objects(before)
    assert sorted(o.data["motion_index_skeleton"] for o in made) == ["07", "35"]
    by_subject = {o.data["motion_index_skeleton"]: actions_of(o) for o in made}
    assert by_subject == {"35": {"35_01", "35_02"}, "07": {"07_01"}}


@pytest.fixture
def library_blend(tmp_path):
    """A .blend holding a collection "Chars" and an armature "Rig" of subject 35 with 35_01, to link from."""
    def make(amc):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        chars = bpy.data.collections.new("Chars")
        bpy.context.scene.collection.children.link(chars)
        assert bpy.ops.import_anim.asf_amc(filepath=str(amc)) == {"FINISHED"}
        bpy.context.active_object.name = "Rig"
        path = str(tmp_path / "characters.blend")
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        return path
    return make


def link(path, kind, name):
    with bpy.data.libraries.load(path, link=True) as (_, into):
        setattr(into, kind, [name])
    return getattr(into, kind)[0]


def test_import_and_find_similar_with_a_linked_collection_active(library_blend, amc_path, tmp_path):
    """The active collection is linked from another file (objects cannot be added to it): the new
    armatures go to its nearest parent that takes them, as Blender's Add menu does (before: an
    internal error, `Could not (un)link the object ... the collection 'Chars' is linked`, for
    File > Import and for the results armature of the first Find Similar)."""
    path = library_blend(amc_path("35_01"))
    local = bpy.data.collections.new("Local")
    bpy.context.scene.collection.children.link(local)
    chars = link(path, "collections", "Chars")
    local.children.link(chars)
    layer = bpy.context.view_layer.layer_collection.children["Local"].children["Chars"]
    bpy.context.view_layer.active_layer_collection = layer
    assert bpy.context.collection == chars and chars.library is not None
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.asf_amc(filepath=str(amc_path("35_01"))) == {"FINISHED"}
    (arm,) = new_objects(before)
    assert list(arm.users_collection) == [local]
    from motion_index.operators import results_nla
    settings = bpy.context.scene.motion_index
    results_nla.results_armature(bpy.context, settings, str(amc_path("35_02")))
    assert list(settings.results_object.users_collection) == [local]
    assert bpy.context.collection == chars   # still the user's choice


def searched_35_01(cmu, tmp_path):
    """The scene's settings after Build Index (features) of a library of 35_01 and 35_02 and a
    top-1 Find Similar from clip 35_01."""
    library = tmp_path / "library"
    link_files(cmu, library / "35", {"35": ["35_01", "35_02"]})
    settings = bpy.context.scene.motion_index
    settings.library_path, settings.cache_path = str(library), str(tmp_path / "cache")
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    settings.query_source, settings.query_clip, settings.top_k = "CLIP", "35_01", 1
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    return settings


def test_splice_onto_a_linked_armature_is_refused_and_onto_its_override_kept(
        library_blend, amc_path, cmu, tmp_path):
    """An armature linked from another file: its NLA can be changed in memory, but a save keeps the
    library's, so the splice was lost at the next reopen after saying it was done. It is refused
    before anything changes; onto a library override of it the splice is done and kept."""
    path = library_blend(amc_path("35_01"))
    rig = link(path, "objects", "Rig")
    bpy.context.scene.collection.objects.link(rig)
    settings = searched_35_01(cmu, tmp_path)
    settings.splice_target = rig
    actions = sorted(a.name for a in bpy.data.actions)
    with pytest.raises(RuntimeError, match="'Rig' is linked from .*characters.blend.*library override"):
        bpy.ops.motion_index.splice(index=0)
    assert sorted(a.name for a in bpy.data.actions) == actions
    assert not len(rig.animation_data.nla_tracks) and rig.animation_data.action.name == "35_01"
    override = rig.override_create(remap_local_usages=True)
    settings.splice_target = override
    assert bpy.ops.motion_index.splice(index=0) == {"FINISHED"}
    saved = str(tmp_path / "shot.blend")
    bpy.ops.wm.save_as_mainfile(filepath=saved)
    bpy.ops.wm.open_mainfile(filepath=saved)
    (override,) = [o for o in bpy.data.objects if o.override_library is not None]
    assert any(t.name.startswith("35_02 ") for t in override.animation_data.nla_tracks)


def test_a_refused_splice_leaves_the_preview_running(amc_path, cmu, tmp_path):
    """Splice pressed during a preview, onto an armature it refuses: nothing changes, the preview
    too (before: the preview was stopped, its range and track flags put back, by an operator that
    reported an error and left no undo step)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = searched_35_01(cmu, tmp_path)
    bpy.ops.object.armature_add()   # made by hand: an ASF/AMC result is refused on it
    settings.splice_target = bpy.context.active_object
    bpy.context.scene.frame_set(5)
    assert bpy.ops.motion_index.preview(index=0) == {"FINISHED"}
    scene = bpy.context.scene

    def state():
        tracks = settings.results_object.animation_data.nla_tracks
        return (settings.preview_state, scene.use_preview_range, scene.frame_preview_start,
                scene.frame_preview_end, scene.frame_current, [(t.mute, t.is_solo) for t in tracks],
                sorted(a.name for a in bpy.data.actions))
    during = state()
    assert during[0] and during[1] and during[4] != 5
    with pytest.raises(RuntimeError, match="was not imported from an ASF file"):
        bpy.ops.motion_index.splice(index=0)
    assert state() == during
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert scene.frame_current == 5 and not scene.use_preview_range


def test_disabling_the_add_on_during_a_build_leaves_no_build_running(small_linked_library, tmp_path):
    """The add-on disabled while Build Index runs in its worker thread: the build is cancelled, and
    enabled again the scene's settings say no build runs (before: `is_building` stayed set, and
    the window's progress indicator was never ended)."""
    import motion_index
    from motion_index.operators import build_index
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path, settings.cache_path = str(small_linked_library), str(tmp_path / "cache")
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index(threaded=True, workers=1) == {"FINISHED"}
    assert settings.is_building
    motion_index.unregister()
    motion_index.register()
    assert not build_index.job_running()
    assert not bpy.context.scene.motion_index.is_building
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}


@pytest.fixture
def small_linked_library(cmu, tmp_path):
    folder = tmp_path / "linked"
    link_files(cmu, folder / "35", {"35": ["35_01", "35_02"]})
    return folder


def test_an_armature_disabled_in_viewports_in_pose_mode(cmu, tmp_path, small_linked_library):
    """The active armature is in Pose mode and disabled in viewports (the monitor icon), where
    Blender refuses mode changes: an import, a failed import and the first Find Similar (which builds
    the results armature in Object mode) work and leave it in Pose mode, still disabled (before:
    `Operator bpy.ops.object.mode_set.poll() Cannot edit hidden object` for all three)."""
    from motion_index.io_amc import load_clip
    from motion_index.operators import importer
    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.asf_amc(filepath=str(small_linked_library / "35" / "35_01.amc")) == {"FINISHED"}
    (mine,) = new_objects(before)
    bpy.ops.object.mode_set(mode="POSE")
    mine.hide_viewport = True
    assert mine.mode == "POSE" and mine.hide_viewport
    assert bpy.ops.import_anim.asf_amc(filepath=str(cmu / "asfamc" / "07" / "07_01.amc")) == {"FINISHED"}
    assert mine.mode == "OBJECT" and mine.hide_viewport   # the new armature is active, as after any import
    mine.hide_viewport = False
    bpy.context.view_layer.objects.active = mine
    bpy.ops.object.mode_set(mode="POSE")
    mine.hide_viewport = True
    # two skeletons, the second does not fit Blender's frames: rolled back after the first was built
    folder = tmp_path / "two"
    link_files(cmu, folder, {"07": ["07_01"], "09": ["09_12"]})
    names = sorted(o.name for o in bpy.data.objects)
    start = importer.MAX_FRAME - load_clip(folder / "07_01.amc").frame_count - 10
    with pytest.raises(RuntimeError, match="outside Blender's frames"):
        bpy.ops.import_anim.asf_amc(directory=str(folder), frame_start=start, fps_mode='CUSTOM', fps=120.0,
                                    files=[{"name": "07_01.amc"}, {"name": "09_12.amc"}])
    assert sorted(o.name for o in bpy.data.objects) == names
    assert bpy.context.view_layer.objects.active == mine and mine.mode == "POSE" and mine.hide_viewport
    settings = bpy.context.scene.motion_index
    settings.library_path, settings.cache_path = str(small_linked_library), str(tmp_path / "cache")
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    settings.query_source, settings.top_k = "ACTION", 1
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert settings.results_object is not None and [r.clip for r in settings.results] == ["35_02"]
    assert bpy.context.view_layer.objects.active == mine and mine.mode == "POSE" and mine.hide_viewport


def test_preview_while_a_result_strip_is_tweaked(amc_path, small_linked_library, tmp_path):
    """The user tabbed into a result strip (NLA tweak mode: the results armature's action is read-only)
    and then chose another row or pressed Preview: tweak mode is left and that result plays, as
    Find Similar does (before: an internal AttributeError, after the preview's state was recorded, so
    Stop Preview was offered for a preview that never ran; from the list, a traceback in the console)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path, settings.cache_path = str(small_linked_library), str(tmp_path / "cache")
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    settings.query_source, settings.query_clip, settings.top_k = "CLIP", "35_01", 2
    settings.include_self = True
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    res = settings.results_object
    tracks = res.animation_data.nla_tracks

    def tweak(row):
        track = tracks[settings.results[row].track_name]
        track.strips[0].select = True
        tracks.active = track
        res.animation_data.use_tweak_mode = True
        assert res.animation_data.use_tweak_mode

    tweak(0)
    assert bpy.ops.motion_index.preview(index=1) == {"FINISHED"}
    playing = tracks[settings.results[1].track_name]
    assert settings.preview_state and playing.is_solo and not res.animation_data.use_tweak_mode
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"} and not playing.is_solo
    tweak(1)
    settings.auto_preview = True
    settings.results_index = 0   # a click on the first row
    assert settings.preview_state and tracks[settings.results[0].track_name].is_solo
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
