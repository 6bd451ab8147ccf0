"""BVH clips in Blender, headless through bpy.ops: a mixed AMC + BVH library, Find Similar from an
armature Blender's own BVH importer made, BVH results on the NLA (imported by Blender's importer),
preview, splice between armatures of the same skeleton and a clear refusal otherwise.

References: Blender's own BVH importer and NLA evaluation (pose bone heads after frame_set), and
the file read by io_amc.bvh (independent of the armature read back through the F-curves).
"""

import shutil

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def library(cmu, tmp_path_factory):
    lib = tmp_path_factory.mktemp("bvh_lib")
    (lib / "07").mkdir()
    (lib / "bvh").mkdir()
    for f in ("07.asf", "07_01.amc", "07_02.amc"):
        shutil.copy(cmu / "asfamc" / "07" / f, lib / "07" / f)
    for f in ("02_01.bvh", "07_03.bvh", "09_06.bvh"):
        shutil.copy(cmu / "bvh" / f, lib / "bvh" / f)
    return lib


def fresh_scene(library, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path = str(library)
    settings.cache_path = str(tmp_path / "cache")
    settings.technique = "dtw_3d"
    return settings


def import_bvh_by_hand(path, scale=0.01):
    """What a user does: File > Import > BVH (Blender's own importer, its own options)."""
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale) == {"FINISHED"}
    (obj,) = [o for o in bpy.data.objects if o not in before]
    return obj


def as_strip(obj):
    adt = obj.animation_data
    action = adt.action
    track = adt.nla_tracks.new()
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    adt.action = None
    strip.select = True
    return strip


def test_armature_read_back_equals_the_file(cmu, registered):
    """Find Similar's reading of a BVH armature (F-curves through the rest matrices) gives the
    canonical positions of the file itself, within 1 mm."""
    from motion_index.io_amc.bvh import read_bvh
    from motion_index.io_amc.bvh_canonical import canonical_motion
    from motion_index.operators import bvh_blender
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for name in ("07_03.bvh", "16_15_imusim-mb75.bvh"):
        path = cmu / "bvh" / name
        obj = import_bvh_by_hand(path, scale=0.01)
        action = obj.animation_data.action
        canon = canonical_motion(read_bvh(path), drop_tpose=False)
        got = bvh_blender.canonical_from_armature(obj, action, 1, 40)
        assert got.unit == "m"  # armature units: the file's cm at scale 0.01
        assert np.abs(got.positions - canon.positions[:40]).max() < 1e-3, name



@pytest.mark.parametrize("prefix", ["Character1_", "Bip001 "])
def test_an_armature_of_prefixed_joint_names_reads_back_as_the_plain_file(cmu, registered, tmp_path, prefix):
    """An armature Blender's importer made from 07_03.bvh with every joint prefixed (MotionBuilder's
    HumanIK Character1_, 3ds Max's Bip001): Find Similar reads it as the plain file, within 1 mm
    (it said the skeleton was unknown)."""
    import re
    from motion_index.io_amc.bvh import read_bvh
    from motion_index.io_amc.bvh_canonical import canonical_motion
    from motion_index.operators import bvh_blender
    bpy.ops.wm.read_factory_settings(use_empty=True)
    src = cmu / "bvh" / "07_03.bvh"
    text = re.sub(r"^(\s*(?:ROOT|JOINT)[ \t]+)(\S+)", lambda m: m.group(1) + prefix + m.group(2),
                  src.read_text(encoding="latin-1"), flags=re.M)
    path = tmp_path / "prefixed.bvh"
    path.write_text(text, encoding="latin-1")
    obj = import_bvh_by_hand(path, scale=0.01)
    got = bvh_blender.canonical_from_armature(obj, obj.animation_data.action, 1, 40)
    canon = canonical_motion(read_bvh(src), drop_tpose=False)
    assert np.abs(got.positions - canon.positions[:40]).max() < 1e-3

def test_bvh_library_in_blender(library, registered, tmp_path):
    from motion_index.operators import bvh_blender
    # Find Similar from a strip of an armature Blender's BVH importer made
    settings, user = searched_from_a_hand_import(library, tmp_path)
    assert settings.index_clips == 5
    results = list(settings.results)
    clips = [r.clip for r in results]
    assert clips[0] == "07_03" and set(clips) == {"07_01", "07_02", "07_03", "02_01", "09_06"}
    assert all(r.track_name for r in results)

    # BVH results sit on a results armature of their skeleton, imported by Blender's importer
    bvh_rows = [r for r in results if r.path.endswith(".bvh")]
    amc_rows = [r for r in results if r.path.endswith(".amc")]
    bvh_arm = bpy.data.objects[bvh_rows[0].armature_name]
    assert {r.armature_name for r in bvh_rows} == {bvh_arm.name} and bvh_arm.get(bvh_blender.BVH_SIGNATURE)
    assert {r.armature_name for r in amc_rows} == {settings.results_object.name}

    # preview solos the BVH result's track; Blender's evaluation puts the hip where the file says
    i = clips.index("09_06")
    assert bpy.ops.motion_index.preview(index=i) == {"FINISHED"}
    item = settings.results[i]
    track = bvh_arm.animation_data.nla_tracks[item.track_name]
    assert track.is_solo
    from motion_index.io_amc.bvh import read_bvh, forward_kinematics
    from motion_index.io_amc.skeleton import Y_UP_TO_Z_UP
    b = read_bvh(library / "bvh" / "09_06.bvh")
    _, heads = forward_kinematics(b)
    s = track.strips[0]
    scene = bpy.context.scene
    frame = int(s.frame_start) + 3
    source = int(round(s.action_frame_start)) + 3  # file frame (1 action frame per file frame here)
    scene.frame_set(frame)
    hip = np.array(bvh_arm.matrix_world @ bvh_arm.pose.bones["hip"].head)
    want = np.array(bvh_arm.matrix_world.to_3x3()) @ (bvh_arm["bvh_scale"] * Y_UP_TO_Z_UP @ heads[source - 1, 0])
    want += np.array(bvh_arm.matrix_world.translation)
    assert np.abs(hip - want).max() < 1e-3
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}

    # splice: a BVH result onto the CMU-skeleton armature is refused, saying why; onto an armature of
    # its own skeleton it works
    before = len(user.animation_data.nla_tracks)
    amc_arm = settings.results_object
    settings.splice_target = None
    bpy.context.view_layer.objects.active = amc_arm
    other = import_bvh_by_hand(library / "bvh" / "02_01.bvh")
    cmu_user = bpy.data.objects.new("cmu copy", amc_arm.data)
    bpy.context.scene.collection.objects.link(cmu_user)
    settings.splice_target = cmu_user
    with pytest.raises(RuntimeError, match="09_06 is a BVH clip .* splice needs the same skeleton"):
        bpy.ops.motion_index.splice(index=i)
    assert cmu_user.animation_data is None or not len(cmu_user.animation_data.nla_tracks)
    other[bvh_blender.BVH_SIGNATURE] = bvh_arm[bvh_blender.BVH_SIGNATURE]  # made by us from the same skeleton
    settings.splice_target = other
    assert bpy.ops.motion_index.splice(index=i) == {"FINISHED"}
    assert len(other.animation_data.nla_tracks) >= 1
    assert len(user.animation_data.nla_tracks) == before
    # a body part of a BVH result: its bones found through the name table (Daz's leg bones)
    settings.splice_part = "legs"
    assert bpy.ops.motion_index.splice(index=i) == {"FINISHED"}
    from motion_index.operators import anim_compat as ac, root_motion
    legs = other.animation_data.nla_tracks[-1].strips[0].action
    animated = {root_motion.bone_of(fc.data_path) for fc in ac.fcurves(legs)}
    assert animated == {"lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot"}
    settings.splice_part = "all"

    # Import Result brings the BVH clip in through Blender's importer at the file's unit
    assert bpy.ops.motion_index.import_result(index=i) == {"FINISHED"}
    imported = bpy.data.objects["09_06"]
    assert imported.get(bvh_blender.BVH_PATH, "").endswith("09_06.bvh") and abs(imported["bvh_scale"] - 0.01) < 1e-12

    # clearing the results removes every results armature
    assert bpy.ops.motion_index.clear_results() == {"FINISHED"}
    assert not [o for o in bpy.data.objects if o.get("motion_index_results")]


def test_find_similar_on_an_unknown_armature_says_why(library, registered, tmp_path):
    settings = fresh_scene(library, tmp_path)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    arm = bpy.data.armatures.new("blob")
    obj = bpy.data.objects.new("blob", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    b = arm.edit_bones.new("Tentacle")
    b.head, b.tail = (0, 0, 0), (0, 0, 1)
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.animation_data_create()
    action = bpy.data.actions.new("wiggle")
    obj.animation_data.action = action
    obj.keyframe_insert('pose.bones["Tentacle"].location', frame=1)
    obj.keyframe_insert('pose.bones["Tentacle"].location', frame=20)
    settings.query_source = "ACTION"
    from motion_index.operators.search import run_search
    from motion_index.operators.state import SceneError
    with pytest.raises(SceneError, match="name table"):
        run_search(bpy.context, settings)


def test_a_bad_bvh_leaves_the_scene_as_it_was(cmu, registered, tmp_path):
    from motion_index.io_amc.errors import AcclaimError
    from motion_index.operators import bvh_blender
    bpy.ops.wm.read_factory_settings(use_empty=True)
    text = (cmu / "bvh" / "09_06.bvh").read_bytes()
    bad = tmp_path / "cut.bvh"
    bad.write_bytes(text[: len(text) - 500])  # the last frame cut mid-way
    before = (set(bpy.data.objects), set(bpy.data.actions), set(bpy.data.armatures))
    with pytest.raises(AcclaimError, match=r"truncated file: frame \d+ has \d+ of 132 values") as e:
        bvh_blender.import_bvh(bpy.context, bad)
    assert e.value.path.endswith("cut.bvh") and e.value.line
    assert (set(bpy.data.objects), set(bpy.data.actions), set(bpy.data.armatures)) == before


def test_a_joint_name_used_twice_has_blenders_bone_names_and_reads_back(cmu, registered, tmp_path):
    """07_03.bvh with both ``lIndex2`` and ``rIndex2`` named ``Index2``: Blender's own importer
    names the bones as the reader names the joints (``Index2``, ``Index2.001``), and the armature
    reads back as the file, within 1 mm (the reader refused the file)."""
    import re
    import warnings
    from motion_index.io_amc.bvh import read_bvh
    from motion_index.io_amc.bvh_canonical import canonical_motion
    from motion_index.operators import bvh_blender
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = tmp_path / "dup.bvh"
    path.write_text(re.sub(r"(?m)^(\s*JOINT )[lr]Index2\s*$", r"\1Index2",
                           (cmu / "bvh" / "07_03.bvh").read_text(encoding="latin-1")), encoding="latin-1")
    obj = import_bvh_by_hand(path, scale=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bvh = read_bvh(path)
    assert [b.name for b in obj.data.bones] == bvh.names and "Index2.001" in bvh.names
    got = bvh_blender.canonical_from_armature(obj, obj.animation_data.action, 1, 40)
    assert np.abs(got.positions - canonical_motion(bvh, drop_tpose=False).positions[:40]).max() < 1e-3


def test_a_z_up_file_stands_in_the_scene_as_the_index_reads_it(cmu, registered, tmp_path):
    """07_01.bvh under a root that lays it along +Z (a Z-up exporter's file): Blender's importer
    is given the file's up axis, so every bone stands where it stands in the original file's
    import (to 0.1 mm), and reading the armature back gives the index's positions."""
    from motion_index.io_amc.bvh import read_bvh
    from motion_index.io_amc.bvh_canonical import canonical_motion
    from motion_index.operators import bvh_blender
    bpy.ops.wm.read_factory_settings(use_empty=True)
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1")
    head, motion = text.split("MOTION", 1)
    body = "\n".join("  " + s for s in head.split("HIERARCHY", 1)[1].strip("\n").split("\n"))
    lines = motion.strip("\n").split("\n")
    rows = [("0 0 0 0 0 90 " + s) if i >= 2 and s.strip() else s for i, s in enumerate(lines)]
    zup = tmp_path / "zup.bvh"
    zup.write_text("HIERARCHY\nROOT World\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition "
                   "Zrotation Yrotation Xrotation\n" + body.replace("ROOT", "JOINT", 1) + "\n}\nMOTION\n"
                   + "\n".join(rows) + "\n", encoding="latin-1")
    from motion_index.io_amc.errors import SkeletonWarning
    original, _, _ = bvh_blender.import_bvh(bpy.context, cmu / "bvh" / "07_01.bvh")
    with pytest.warns(SkeletonWarning, match=r"along the file's \+Z axis"):
        assert canonical_motion(read_bvh(zup)).up == "+Z"
        turned, action, canon = bvh_blender.import_bvh(bpy.context, zup)
    names = [b.name for b in original.pose.bones]
    for frame in (1, 60, 200):
        bpy.context.scene.frame_set(frame)
        deps = bpy.context.evaluated_depsgraph_get()
        a, b = original.evaluated_get(deps), turned.evaluated_get(deps)
        pa = np.array([tuple(a.matrix_world @ a.pose.bones[n].head) for n in names])
        pb = np.array([tuple(b.matrix_world @ b.pose.bones[n].head) for n in names])
        assert np.abs(pa - pb).max() < 1e-4, frame
    back = bvh_blender.canonical_from_armature(turned, action, 1, 30)
    plain = bvh_blender.canonical_from_armature(original, original.animation_data.action, 1, 30)
    assert not back.warnings and np.abs(back.positions - plain.positions).max() < 1e-3
    with pytest.warns(SkeletonWarning):
        whole = canonical_motion(read_bvh(zup), drop_tpose=False)   # frame 1 kept, as on the armature
    assert np.abs(back.positions[0] - whole.positions[0]).max() < 1e-3


def _library_with_a_bad_file(cmu, root, bad, kind):
    """07_01..07_04 (Find Similar from 07_03 ranks them 07_03, 07_04, 07_02, 07_01), the clip ``bad``
    as bad_<clip>.bvh with a UTF-8 byte order mark ("bom") or a Latin-1 byte in a joint name
    ("latin"): the reader takes both, Blender's importer refuses both."""
    root.mkdir()
    for clip in ("07_01", "07_02", "07_03", "07_04"):
        data = (cmu / "bvh" / f"{clip}.bvh").read_bytes()
        if clip == bad:
            if kind == "bom":
                data = b"\xef\xbb\xbf" + data
            else:
                assert b"JOINT leftEye" in data
                data = data.replace(b"JOINT leftEye", b"JOINT l\xe9ftEye", 1)
            clip = f"bad_{clip}"
        (root / f"{clip}.bvh").write_bytes(data)
    return root / f"bad_{bad}.bvh"


@pytest.mark.parametrize("kind, rank, cleaned", [
    ("bom", 1, True), ("bom", 2, True), ("bom", 4, True), ("latin", 1, True), ("latin", 4, True),
    ("bom", 1, False), ("bom", 2, False), ("bom", 4, False), ("latin", 2, False)])
def test_a_result_blenders_importer_refuses(cmu, registered, tmp_path, monkeypatch, capfd, kind, rank, cleaned):
    """A result file the reader takes and Blender's importer refuses (a byte order mark, a Latin-1
    name), ranked 1st, 2nd or 4th: it is imported from a cleaned copy (in a temporary folder that is
    removed; the user's file unchanged); when even that fails (``cleaned`` False: no copy made) the
    other results are placed and one line names the file, or, as the best result, the search is
    refused. No internal error, no traceback in a message, and the scene gains only what is placed."""
    import tempfile
    from motion_index.operators import bvh_blender
    bad_clip = {1: "07_03", 2: "07_04", 4: "07_01"}[rank]
    bad = _library_with_a_bad_file(cmu, tmp_path / "lib", bad_clip, kind)
    original = bad.read_bytes()
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    if not cleaned:
        monkeypatch.setattr(bvh_blender, "cleaned_bytes", lambda path: None)
    settings = fresh_scene(tmp_path / "lib", tmp_path)
    settings.technique = "dtw_quat"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    settings.query_source = "CLIP"
    settings.query_clip = "bad_07_03" if rank == 1 else "07_03"
    settings.top_k = 10
    settings.include_self = True
    names = lambda: (set(bpy.data.objects.keys()), set(bpy.data.actions.keys()), set(bpy.data.armatures.keys()))
    before = names()
    capfd.readouterr()
    try:
        result, error = bpy.ops.motion_index.search(), ""
    except RuntimeError as e:
        result, error = {"CANCELLED"}, str(e)
    out = capfd.readouterr()
    # the operator's reports (Blender's importer prints its own traceback when it fails, cleaned False)
    messages = error + "\n" + "\n".join(s for s in out.out.splitlines() if s.startswith(("Warning:", "Info:")))
    assert "internal error" not in messages and "Traceback" not in messages
    if cleaned:  # nothing failed at all
        assert "Traceback" not in out.out + out.err and "Error:" not in out.out + out.err
    assert bad.read_bytes() == original and not list(temp.iterdir())
    clips = [r.clip for r in settings.results]
    if rank == 1 and not cleaned:   # the best result cannot be imported: refused, nothing changed
        assert result == {"CANCELLED"} and not clips and names() == before
        (line,) = [s for s in error.splitlines() if "bad_07_03" in s]
        assert "Blender's BVH importer failed" in line and "Traceback" not in error and line == error.strip()
        return
    assert result == {"FINISHED"}, messages
    assert clips[rank - 1] == f"bad_{bad_clip}" and len(clips) == 4
    placed = [r for r in settings.results if r.track_name]
    assert len(placed) == (4 if cleaned else 3)
    objects, actions, armatures = names()
    assert objects - before[0] == {r.armature_name for r in placed} and before[0] <= objects
    assert actions - before[1] == {r.action_name for r in placed} and before[1] <= actions
    # one results armature per skeleton (a renamed joint is another skeleton)
    assert armatures - before[2] == {bpy.data.objects[r.armature_name].data.name for r in placed}
    assert before[2] <= armatures
    warned = [s for s in messages.splitlines() if "not placed" in s]
    if cleaned:
        assert not warned
        row = settings.results[rank - 1]
        assert bpy.data.actions[row.action_name]["source_path"] == str(bad)
    else:
        (line,) = warned
        assert f"bad_{bad_clip}" in line and str(bad) in line and "Blender's BVH importer failed" in line


def test_a_strip_that_moves_no_bone_of_a_bvh_armature_is_refused(library, registered, tmp_path):
    """A strip of an action keyed by hand (object location, a bone the armature lacks) on an armature
    Blender's BVH importer made: refused as on an ASF armature, nothing changed (before: searched as
    the rest pose, every result with the same score)."""
    settings = fresh_scene(library, tmp_path)
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    obj = import_bvh_by_hand(library / "bvh" / "07_03.bvh")
    from motion_index.operators import anim_compat as ac
    action, _, bag = ac.new_action(bpy.data, "not a mocap action")
    ac.add_fcurve(bag, "location", 0, [1, 50], [0.0, 1.0])
    ac.add_fcurve(bag, 'pose.bones["tail"].location', 2, [1, 50], [0.0, 1.0])
    obj.animation_data.nla_tracks.new().strips.new("odd", 1, action).select = True
    settings.query_source = "STRIP"
    objects, actions = sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions)
    with pytest.raises(RuntimeError, match="animates none of the bones"):
        bpy.ops.motion_index.search()
    assert (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions)) == (objects, actions)
    assert not len(settings.results)


def searched_from_a_hand_import(library, tmp_path, scale=0.01):
    """(settings, the armature File > Import > BVH made of 07_03.bvh) after Build Index and a top-5
    Find Similar from its strip at the files' rate."""
    settings = fresh_scene(library, tmp_path)
    bpy.context.scene.render.fps = 120  # the files' rate: one action frame per file frame
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    user = import_bvh_by_hand(library / "bvh" / "07_03.bvh", scale=scale)
    as_strip(user)
    bpy.context.view_layer.objects.active = user
    settings.query_source = "STRIP"
    settings.top_k = 5
    settings.include_self = True
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    return settings, user


def test_bvh_results_of_a_file_saved_by_an_older_version(library, registered, tmp_path):
    """A file saved by a version that did not list the BVH results armatures in the settings
    (``bvh_results_objects``): after File > Open its results preview and Clear Results removes
    their armature, and a marked copy of it stays the user's (before: 'The results armature is
    gone: search again', and Clear Results left it)."""
    settings, _ = searched_from_a_hand_import(library, tmp_path)
    row = next(r for r in settings.results if r.clip == "09_06")
    index, name = list(settings.results).index(row), row.armature_name
    assert settings.bvh_results_objects[0].object.name == name
    settings.bvh_results_objects.clear()   # as an older version saved it
    copy = bpy.data.objects[name].copy()   # a copy: marked too
    bpy.context.scene.collection.objects.link(copy)
    path = str(tmp_path / "older.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    settings = bpy.context.scene.motion_index
    copy_name = next(o.name for o in bpy.data.objects if o.name not in (name,) and o.get("bvh_signature")
                     and o.get("motion_index_results"))
    assert bpy.ops.motion_index.preview(index=index) == {"FINISHED"}
    assert bpy.data.objects[name].animation_data.nla_tracks[settings.results[index].track_name].is_solo
    assert not any(t.is_solo for t in bpy.data.objects[copy_name].animation_data.nla_tracks)
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert bpy.ops.motion_index.clear_results() == {"FINISHED"}
    assert name not in bpy.data.objects and copy_name in bpy.data.objects


def _heads(obj, frame):
    bpy.context.scene.frame_set(frame)
    return {b.name: np.array(b.head) for b in obj.pose.bones}


@pytest.mark.parametrize("scale", [1.0, 0.01])
def test_splice_onto_an_armature_blenders_importer_made(library, registered, tmp_path, scale):
    """Splice a BVH result onto the armature File > Import > BVH made of a file of its skeleton, at
    Blender's default Scale 1.0 and at the results' 0.01 (before: refused, 'not an armature of its
    skeleton'): Blender's evaluation puts every bone head where the result's file says, at the
    armature's scale. An import with another rotation mode is refused, saying why."""
    from motion_index.io_amc.bvh import forward_kinematics, read_bvh
    from motion_index.io_amc.skeleton import Y_UP_TO_Z_UP
    settings, user = searched_from_a_hand_import(library, tmp_path, scale=scale)
    index = [r.clip for r in settings.results].index("07_03")
    settings.splice_target = user
    settings.align_root = False
    settings.blend_in = settings.blend_out = 0.0
    scene = bpy.context.scene
    scene.frame_set(50)
    assert bpy.ops.motion_index.splice(index=index) == {"FINISHED"}
    strip = user.animation_data.nla_tracks[-1].strips[0]
    assert strip.frame_start == 50
    bvh = read_bvh(library / "bvh" / "07_03.bvh")
    _, heads = forward_kinematics(bvh)
    for t in (5, 60):
        got = _heads(user, 50 + t)
        source = int(round(strip.action_frame_start)) + t  # file frame (1 action frame per file frame)
        want = {j.name: scale * Y_UP_TO_Z_UP @ heads[source - 1, k] for k, j in enumerate(bvh.joints)}
        assert set(got) == set(want)
        assert max(np.abs(got[n] - want[n]).max() for n in got) < 1e-3 * scale   # a thousandth of a file unit
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.bvh(filepath=str(library / "bvh" / "07_03.bvh"), global_scale=scale,
                                   rotate_mode="QUATERNION") == {"FINISHED"}
    (settings.splice_target,) = [o for o in bpy.data.objects if o not in before]
    with pytest.raises(RuntimeError, match="not an armature of its skeleton .*rotation mode QUATERNION"):
        bpy.ops.motion_index.splice(index=index)


def _search_from_hand_import(settings, path, scale, include_self):
    """Find Similar (top 5, Active action) from the armature File > Import > BVH made of ``path``."""
    user = import_bvh_by_hand(path, scale=scale)
    bpy.context.view_layer.objects.active = user
    settings.query_source = "ACTION"
    settings.top_k = 5
    settings.include_self = include_self
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    return [r.clip for r in settings.results]


@pytest.mark.parametrize("scale", [1.0, 0.01])
def test_a_hand_import_of_a_library_file_is_its_own_clip(library, registered, tmp_path, scale):
    """An armature File > Import > BVH made of the library's 07_03.bvh (Blender's default Scale 1.0
    and 0.01) records no file: its motion is verified against the library's 07_03 (every file frame
    within 1 mm), so 'Include query clip' off leaves 07_03 out (before: it was rank 1) and on it is
    rank 1."""
    settings = fresh_scene(library, tmp_path)
    bpy.context.scene.render.fps = 120
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    path = library / "bvh" / "07_03.bvh"
    assert "07_03" not in _search_from_hand_import(settings, path, scale, False)
    assert len(settings.results) == 4
    assert _search_from_hand_import(settings, path, scale, True)[0] == "07_03"


def test_a_hand_import_at_another_frame_rate_names_its_file_frames(library, registered, tmp_path):
    """07_03.bvh (120 frames/s) imported by hand into a 24 frames/s scene with Blender's Scale FPS
    (a key every 0.2 frames): the query from a strip of action frames 21-60 is the library's 07_03,
    file frames 101-296 (Blender's importer keys file frame f at 1 + (f - 1) / 5)."""
    from motion_index.operators import build_index
    from motion_index.operators.search import armature_query
    settings = fresh_scene(library, tmp_path)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.bvh(filepath=str(library / "bvh" / "07_03.bvh"), use_fps_scale=True) == {"FINISHED"}
    (user,) = [o for o in bpy.data.objects if o not in before]
    strip = as_strip(user)
    strip.action_frame_start, strip.action_frame_end = 21, 60
    bpy.context.view_layer.objects.active = user
    settings.query_source = "STRIP"
    query, _ = armature_query(bpy.context, settings, build_index.open_index(settings))
    assert (query.clip, query.start, query.end) == ("07_03", 101, 296)


@pytest.mark.parametrize("edit", ["one frame", "other motion"])
def test_a_hand_import_of_another_file_of_the_same_name_is_not_the_library_clip(
        cmu, library, registered, tmp_path, edit):
    """A file named 07_03.bvh in another folder, the library's 07_03 with one frame's root moved by
    one file unit, or 07_01's motion: its hand import is not taken for the library's 07_03, which
    stays in the results with 'Include query clip' off."""
    settings = fresh_scene(library, tmp_path)
    bpy.context.scene.render.fps = 120
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    other = tmp_path / "elsewhere"
    other.mkdir()
    if edit == "one frame":
        lines = (library / "bvh" / "07_03.bvh").read_text(encoding="latin-1").split("\n")
        row = lines.index("MOTION") + 3 + 100    # file frame 101
        values = lines[row].split()
        values[0] = repr(float(values[0]) + 1.0)
        lines[row] = " ".join(values)
        (other / "07_03.bvh").write_text("\n".join(lines), encoding="latin-1")
    else:
        shutil.copy(cmu / "bvh" / "07_01.bvh", other / "07_03.bvh")
    for scale in (1.0, 0.01):
        assert "07_03" in _search_from_hand_import(settings, other / "07_03.bvh", scale, False)


def _preview_snapshot(objects):
    """What a preview changes on each armature and in the scene, as plain values."""
    scene = bpy.context.scene
    out = [scene.frame_current, scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end]
    for obj in objects:
        adt = obj.animation_data
        out.append((obj.name, [list(r) for r in obj.matrix_world], adt.action.name if adt.action else None,
                    [(t.name, t.mute, t.is_solo) for t in adt.nla_tracks]))
    return out


@pytest.mark.parametrize("order", ["amc first", "bvh first"])
def test_stop_preview_restores_every_armature_the_preview_moved_to(library, registered, tmp_path, order):
    """Preview an AMC result (on the results armature), then a BVH result (on the BVH results
    armature), or the reverse, then Stop Preview: both armatures' track mute/solo flags, matrices and
    actions and the scene's frame and preview range are as before the first preview (before: only
    the first armature was put back, the second kept its result soloed, moved). Moving to the second
    armature puts the first back at once."""
    settings, _ = searched_from_a_hand_import(library, tmp_path)
    settings.align_preview = True
    rows = list(settings.results)
    amc = next(i for i, r in enumerate(rows) if r.path.endswith(".amc"))
    bvh = next(i for i, r in enumerate(rows) if r.path.endswith(".bvh") and r.clip != "07_03")
    arms = [bpy.data.objects[rows[i].armature_name] for i in (amc, bvh)]
    assert arms[0] != arms[1]
    scene = bpy.context.scene
    scene.frame_set(7)
    scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end = True, 3, 9
    for obj in arms:   # a state of the user's own on each armature, for the preview to change
        obj.animation_data.nla_tracks[0].mute = True
        obj.animation_data.action = obj.animation_data.nla_tracks[-1].strips[0].action
        obj.location = (0.5, -1.0, 0.25)
    bpy.context.view_layer.update()
    before = _preview_snapshot(arms)
    first, second = (amc, bvh) if order == "amc first" else (bvh, amc)
    assert bpy.ops.motion_index.preview(index=first) == {"FINISHED"}
    one = arms[0] if first == amc else arms[1]
    assert one.animation_data.nla_tracks[settings.results[first].track_name].is_solo
    assert bpy.ops.motion_index.preview(index=second) == {"FINISHED"}
    two = arms[1] if one == arms[0] else arms[0]
    assert two.animation_data.nla_tracks[settings.results[second].track_name].is_solo
    assert _preview_snapshot([one])[4] == before[4 + arms.index(one)]   # the first armature put back
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert _preview_snapshot(arms) == before
    assert not settings.preview_state and not len(settings.preview_others)
