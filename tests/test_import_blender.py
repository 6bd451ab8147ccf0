"""The Blender importer against io_amc's FK on every shared clip, against Blender's own BVH
importer on MotionBuilder's conversion of 16_15, across subjects, and back from actions."""

import pathlib

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from motion_index.io_amc import MotionIndexError, load_clip, read_asf  # noqa: E402
from motion_index.io_amc.rotations import matrix_to_quat, quat_angle  # noqa: E402
from motion_index.io_amc.skeleton import Y_UP_TO_Z_UP as G  # noqa: E402
from motion_index.operators import anim_compat as ac  # noqa: E402
from motion_index.operators import importer  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]
MM = 1e-3


def evaluated_heads(obj, names, frame):
    """World-space heads of the depsgraph-evaluated pose bones at ``frame``."""
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mw = ev.matrix_world
    return np.array([tuple(mw @ ev.pose.bones[n].head) for n in names])


def reference_heads(clip, positions):
    """io_amc heads: a bone starts at its parent joint's end point; the root bone at the root."""
    parents = clip.rest.parents.copy()
    parents[0] = 0
    return positions[:, parents]


def sample_frames(n, count=5):
    return sorted({int(round(x)) for x in np.linspace(1, n, count)})


def subjects(cmu):
    for folder in sorted((cmu / "asfamc").iterdir()):
        amcs = sorted(folder.glob("*.amc"))
        if amcs:
            yield folder / f"{folder.name}.asf", amcs


def test_every_shared_clip_matches_io_amc_fk(cmu, empty):
    """All 95 clips, one armature per subject with all its actions: evaluated heads = FK."""
    n_clips = 0
    for asf, amcs in subjects(cmu):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj, actions = importer.import_clips(bpy.context, asf, amcs)
        assert [a.name for a in actions] == [p.stem for p in amcs]
        assert obj.animation_data.action == actions[0]
        parked = [t for t in obj.animation_data.nla_tracks]
        assert len(parked) == len(amcs) - 1 and all(t.mute for t in parked)
        assert {t.strips[0].action.name for t in parked} == {p.stem for p in amcs[1:]}
        for amc, action in zip(amcs, actions):
            clip = load_clip(amc, asf)
            assert action["frame_count"] == clip.frame_count and action["frame_rate"] == 120.0
            assert pathlib.Path(action["source_path"]) == amc
            ac.assign_action(obj, action)
            ref = reference_heads(clip, clip.positions())
            for f in sample_frames(clip.frame_count):
                got = evaluated_heads(obj, clip.rest.names, f)
                err = np.abs(got - ref[f - 1]).max()
                assert err < 0.1 * MM, f"{amc.stem} frame {f}: {err * 1000:.4f} mm"
            n_clips += 1
    assert n_clips == 95


def _bvh_joint_names(obj):
    return [b.name for b in obj.data.bones]


def test_matches_blender_bvh_importer_on_motionbuilder_conversion(cmu, empty):
    """16_15 vs MotionBuilder's BVH read by Blender's BVH importer (cm, global_scale 0.01).

    MotionBuilder kept the AMC's root translation at every frame but plotted rotations at 30 of
    the 120 frames/s: BVH frames 1, 5, 9, ... carry the AMC's own rotations and the frames in
    between are its interpolation. So root heads are compared on every frame and every bone head
    on every frame that holds an AMC sample (118 of 471)."""
    bvh = cmu / "bvh" / "16_15_imusim-mb75.bvh"
    bpy.ops.import_anim.bvh(filepath=str(bvh), global_scale=0.01)
    ref_obj = bpy.context.object
    asf, amc = cmu / "asfamc" / "16" / "16.asf", cmu / "asfamc" / "16" / "16_15.amc"
    obj, _ = importer.import_clips(bpy.context, asf, [amc])
    names = _bvh_joint_names(ref_obj)
    assert set(names) <= set(obj.data.bones.keys())
    assert set(obj.data.bones.keys()) - set(names) == {"lhipjoint", "rhipjoint"}
    n = load_clip(amc).frame_count
    assert int(ref_obj.animation_data.action.frame_range[1]) == n
    worst_root = worst = 0.0
    for f in range(1, n + 1):
        if f % 4 == 1:
            a = evaluated_heads(ref_obj, names, f)
            b = evaluated_heads(obj, names, f)
            worst = max(worst, np.abs(a - b).max())
        a = evaluated_heads(ref_obj, ["root"], f)
        b = evaluated_heads(obj, ["root"], f)
        worst_root = max(worst_root, np.abs(a - b).max())
    assert worst < 1 * MM, f"bone heads differ by {worst * 1000:.3f} mm"
    assert worst_root < 1 * MM, f"root differs by {worst_root * 1000:.3f} mm"


def _evaluated_dof_rotations(obj, skeleton, frame):
    """M per joint from the evaluated pose (not the F-curves): the bone's rotation relative to
    its parent and rest, R = (rest_rel)^-1 parent^-1 pose, turned into M = K^-1 R K with K from
    this armature's own rest matrices."""
    from motion_index.io_amc import Rest
    rest = Rest(skeleton)
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    out = []
    for j, name in enumerate(rest.names):
        pb = ev.pose.bones[name]
        bone = obj.data.bones[name]
        pose = np.array(pb.matrix)[:3, :3]
        p = np.array(bone.matrix_local)[:3, :3]
        if pb.parent is None:
            r = p.T @ pose
        else:
            pp = np.array(pb.parent.matrix)[:3, :3]
            ppr = np.array(bone.parent.matrix_local)[:3, :3]
            r = p.T @ ppr @ pp.T @ pose
        k = p.T @ G @ rest.axes[j]
        out.append(k.T @ r @ k)
    return matrix_to_quat(np.array(out))


def test_action_plays_with_the_same_joint_rotations_on_another_subject(amc_path, cmu, empty):
    """35_01 on subject 07's armature: the evaluated joint rotations M equal the AMC's own angles
    (io_amc) and those on subject 35's armature, within 0.5 degrees."""
    asf35, asf07 = cmu / "asfamc/35/35.asf", cmu / "asfamc/07/07.asf"
    arm35, (action,) = importer.import_clips(bpy.context, asf35, [amc_path("35_01")])
    arm07, _ = importer.import_clips(bpy.context, asf07, [])
    ac.assign_action(arm07, action)
    clip = load_clip(amc_path("35_01"))
    sk35, sk07 = read_asf(asf35), read_asf(asf07)
    assert sk35.bone_names == sk07.bone_names
    worst = 0.0
    for f in sample_frames(clip.frame_count, 8):
        m35 = _evaluated_dof_rotations(arm35, sk35, f)
        m07 = _evaluated_dof_rotations(arm07, sk07, f)
        worst = max(worst, np.degrees(quat_angle(m35, m07)).max(),
                    np.degrees(quat_angle(m07, clip.rotations[f - 1])).max())
    assert worst < 0.5, f"{worst:.3f} degrees"
    # the subjects' bones run in directions up to ~18 degrees apart: bones aligned to their ASF
    # directions would give each subject its own K, and this check would fail
    turn = max(np.degrees(np.arccos(np.clip(b1.direction @ b2.direction, -1, 1)))
               for b1, b2 in zip(sk35.bones, sk07.bones))
    assert turn > 10.0


def test_clip_from_action_round_trip_and_edits(amc_path, empty):
    clip = load_clip(amc_path("35_01"))
    obj, (action,) = importer.import_clips(bpy.context, clip.skeleton.path, [amc_path("35_01")])
    back = importer.clip_from_action(action, obj, clip.skeleton)
    assert back.frame_count == clip.frame_count and back.fps == 120.0
    assert np.abs(back.positions() - clip.positions()).max() < 0.1 * MM
    # edit: bend the left knee by 0.6 rad at frame 100 only
    curves = ac.fcurves(action)
    fc = ac.find_fcurve(curves, 'pose.bones["ltibia"].rotation_quaternion', 1)
    key = fc.keyframe_points[99]
    assert key.co[0] == 100
    key.co[1] += 0.3
    fc.update()
    edited = importer.clip_from_action(action, obj, clip.skeleton)
    knee = clip.rest.index["ltibia"]
    moved = np.linalg.norm(edited.positions()[:, knee] - clip.positions()[:, knee], axis=-1)
    assert moved[99] > 0.05 and moved[98] < 1e-4 and moved[100] < 1e-4
    # the edited clip is what Blender shows (normalised quaternion, evaluated pose)
    got = evaluated_heads(obj, clip.rest.names, 100)
    assert np.abs(got - reference_heads(edited, edited.positions())[99]).max() < 0.1 * MM


def test_clip_from_action_subrange(amc_path, empty):
    clip = load_clip(amc_path("16_15"))
    obj, (action,) = importer.import_clips(bpy.context, clip.skeleton.path, [amc_path("16_15")])
    part = importer.clip_from_action(action, obj, clip.skeleton, frame_start=40, frame_end=90)
    assert part.frame_count == 51
    assert np.abs(part.positions() - clip.sliced(40, 90).positions()).max() < 0.1 * MM


def test_euler_mode_keys_are_the_amc_angles(amc_path, empty):
    clip = load_clip(amc_path("07_01"))
    obj, (action,) = importer.import_clips(bpy.context, clip.skeleton.path, [amc_path("07_01")],
                                           rotation_mode='EULER')
    assert obj.pose.bones["lfemur"].rotation_mode != 'QUATERNION'
    ref = reference_heads(clip, clip.positions())
    for f in sample_frames(clip.frame_count):
        assert np.abs(evaluated_heads(obj, clip.rest.names, f) - ref[f - 1]).max() < 0.1 * MM
    # the knee (dof rx) is one Euler channel holding the AMC's angle in radians
    knee = [fc for fc in ac.fcurves(action) if fc.data_path == 'pose.bones["ltibia"].rotation_euler']
    assert len(knee) == 1
    amc_text = amc_path("07_01").read_text().splitlines()
    first = next(float(line.split()[1]) for line in amc_text if line.startswith("ltibia "))
    assert abs(abs(knee[0].keyframe_points[0].co[1]) - np.radians(first)) < 1e-5
    back = importer.clip_from_action(action, obj, clip.skeleton)
    assert np.abs(back.positions() - clip.positions()).max() < 0.1 * MM


def test_resampling_custom_scale_and_frame_start(amc_path, empty):
    clip = load_clip(amc_path("35_02"))
    obj, (action,) = importer.import_clips(bpy.context, clip.skeleton.path, [amc_path("35_02")],
                                           fps=30, scale=1.0, frame_start=11, set_scene_fps=True)
    low = clip.resampled(30)
    assert action["frame_rate"] == 30.0 and action["frame_count"] == low.frame_count
    assert bpy.context.scene.render.fps == 30
    assert tuple(action.frame_range) == (11, 10 + low.frame_count)
    ref = reference_heads(low, low.positions(scale=1.0))
    for f in sample_frames(low.frame_count):
        got = evaluated_heads(obj, clip.rest.names, 10 + f)
        assert np.abs(got - ref[f - 1]).max() < 1e-4 * low.frame_count  # file units, float32 keys
    # 60 fps is not a whole divisor of 120 / 1 ... 45 fps resamples by slerp between frames
    obj2, (a45,) = importer.import_clips(bpy.context, clip.skeleton.path, [amc_path("35_02")], fps=45)
    mid = clip.resampled(45)
    assert a45["frame_count"] == mid.frame_count
    got = evaluated_heads(obj2, clip.rest.names, 7)
    assert np.abs(got - reference_heads(mid, mid.positions())[6]).max() < 0.1 * MM


def test_existing_armature_gets_only_actions(amc_path, empty):
    asf = amc_path("35_01").parent / "35.asf"
    obj, _ = importer.import_clips(bpy.context, asf, [amc_path("35_01")])
    counts = (len(bpy.data.objects), len(bpy.data.armatures))
    same, (a2,) = importer.import_clips(bpy.context, asf, [amc_path("35_02")], armature=obj)
    assert same == obj and (len(bpy.data.objects), len(bpy.data.armatures)) == counts
    assert obj.animation_data.action == a2 and a2.name == "35_02"
    clip = load_clip(amc_path("35_02"))
    got = evaluated_heads(obj, clip.rest.names, 30)
    assert np.abs(got - reference_heads(clip, clip.positions())[29]).max() < 0.1 * MM
    other, _ = importer.import_clips(bpy.context, amc_path("16_15").parent / "16.asf", [])
    other.data.bones  # a 16 armature has the same layout: accepted
    with pytest.raises(MotionIndexError, match="does not have the bones"):
        bad = bpy.data.objects.new("not an armature", None)
        importer.import_clips(bpy.context, asf, [amc_path("35_01")], armature=bad)


def test_slot_name_is_shared_and_limits_become_constraints(amc_path, empty):
    asf = amc_path("35_01").parent / "35.asf"
    obj, actions = importer.import_clips(bpy.context, asf, [amc_path("35_01"), amc_path("35_02")],
                                         use_limits=True)
    assert {s.identifier for a in actions for s in a.slots} == {"OB" + ac.SLOT_NAME}
    cons = obj.pose.bones["ltibia"].constraints
    assert len(cons) == 1 and cons[0].type == 'LIMIT_ROTATION' and cons[0].owner_space == 'LOCAL'
    lo, hi = read_asf(asf).bone("ltibia").limits[0]
    assert (cons[0].min_x, cons[0].max_x) == pytest.approx((lo, hi), abs=1e-6)
    assert cons[0].min_y == cons[0].max_y == 0.0  # no ry dof: locked
    assert len(obj.pose.bones["lhipjoint"].constraints) == 0  # no dof, no limits


def test_operator_menu_file_handler_and_asf_alone(cmu, amc_path, empty):
    folder = amc_path("35_01").parent
    # AMCs alone find their ASF beside them
    result = bpy.ops.import_anim.asf_amc(directory=str(folder),
                                         files=[{"name": "35_01.amc"}, {"name": "35_02.amc"}])
    assert result == {'FINISHED'}
    assert [o.name for o in bpy.data.objects] == ["35"]
    assert sorted(a.name for a in bpy.data.actions) == ["35_01", "35_02"]
    assert bpy.context.scene.render.fps == 120
    # a file selected twice, also under another spelling of its path, is imported once
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_anim.asf_amc(directory=str(folder), files=[
        {"name": "35_01.amc"}, {"name": "35_01.amc"}, {"name": "./35_01.amc"}]) == {'FINISHED'}
    assert [a.name for a in bpy.data.actions] == ["35_01"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # an ASF alone: the armature in rest pose, no action
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_anim.asf_amc(filepath=str(cmu / "asfamc/12/12.asf")) == {'FINISHED'}
    obj = bpy.data.objects["12"]
    assert len(bpy.data.actions) == 0 and obj.animation_data is None
    assert len(obj.data.bones) == 31
    handlers = [c for c in bpy.types.FileHandler.__subclasses__() if c.bl_idname == "IO_FH_acclaim"]
    assert handlers and handlers[0].bl_file_extensions == ".asf;.amc"
    assert handlers[0].bl_import_operator == "import_anim.asf_amc"
    from motion_index.operators import import_op
    draw_funcs = getattr(bpy.types.TOPBAR_MT_file_import.draw, "_draw_funcs", [])
    assert import_op.menu_import in draw_funcs


def test_limit_constraints_clamp_the_amc_angles(amc_path, empty):
    """With bone limits, the evaluated pose equals io_amc FK of the AMC angles clamped to the
    ASF limits (35_01 exceeds them at the toes, wrists and thumbs)."""
    from motion_index.io_amc import clip_from_motion, read_amc
    asf = amc_path("35_01").parent / "35.asf"
    obj, _ = importer.import_clips(bpy.context, asf, [amc_path("35_01")], use_limits=True)
    skeleton = read_asf(asf)
    motion = read_amc(amc_path("35_01"), skeleton)
    clamped = 0
    for bone in skeleton.bones:
        for k, (lo, hi) in enumerate(bone.limits):
            values = motion.channels[bone.name][:, k]
            clamped += int(np.sum((values < lo) | (values > hi)))
            motion.channels[bone.name][:, k] = np.clip(values, lo, hi)
    assert clamped > 500
    clip = clip_from_motion(skeleton, motion)
    free = load_clip(amc_path("35_01"))
    ref, unclamped = (reference_heads(c, c.positions()) for c in (clip, free))
    moved = 0.0
    for f in sample_frames(clip.frame_count, 12):
        got = evaluated_heads(obj, clip.rest.names, f)
        assert np.abs(got - ref[f - 1]).max() < 0.1 * MM, f"frame {f}"
        moved = max(moved, np.abs(got - unclamped[f - 1]).max())
    assert moved > 1 * MM  # the limits did change the pose


def test_long_clip_names_stay_apart_within_blenders_name_length(amc_path, empty, tmp_path):
    """Two clips whose file names differ only after Blender's ID name length (63 bytes in 4.5,
    255 in 5.0) become two actions whose names still differ and keep the trial number; the NLA
    tracks too (63 bytes in both)."""
    import shutil
    stem = "session_" + "é" * 110 + "_walk_trial"
    paths = []
    for n in ("01", "02"):
        p = tmp_path / f"{stem}_{n}.amc"
        shutil.copy(amc_path("35_01"), p)
        paths.append(p)
    asf = amc_path("35_01").parent / "35.asf"
    obj, actions = importer.import_clips(bpy.context, asf, paths)
    names = [a.name for a in actions]
    assert names[0] != names[1] and names[0].endswith("trial_01") and names[1].endswith("trial_02")
    assert all(len(n.encode("utf-8")) <= (255 if bpy.app.version >= (5, 0, 0) else 63) for n in names)
    tracks = [t.name for t in obj.animation_data.nla_tracks]
    assert len(set(tracks)) == len(tracks) >= 1
    assert ac.id_name("x" * 10, 63) == "x" * 10
    cut = ac.id_name("ä" * 40 + "_02", 63)   # a two-byte letter is never split
    assert cut.endswith("_02") and len(cut.encode("utf-8")) <= 63 and "~" in cut
    assert ac.id_name("\udcff07_01", 63) == "?07_01"     # a lone surrogate of a file name
    assert ac.id_name("abcdef", 0) == "a~f"               # a limit below 3 bytes counts as 3
