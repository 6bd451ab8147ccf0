"""What an animator does, headless through bpy.ops on real CMU clips: import 35_01, build the index,
find similar from its NLA strip, preview a result and stop, splice one onto the armature, undo,
save and reopen. Then: an action edited after import is searched as edited.

Checks are against independent references: labels.tsv classes and frame counts, file names,
and Blender's own NLA evaluation (pose bone positions after frame_set) for alignment.
"""

import csv
import math
import os

import pytest

bpy = pytest.importorskip("bpy")

pytestmark = pytest.mark.blender

TECHNIQUE = "features"  # the fastest technique to index (about 10 s for the 95 clips on 2 cores)


@pytest.fixture(scope="module")
def cache_base(tmp_path_factory):
    """One cache folder for the whole session: the index is built once, later builds reuse it."""
    path = tmp_path_factory.getbasetemp() / "motion_index_ui_cache"
    path.mkdir(exist_ok=True)
    return path


@pytest.fixture(scope="module")
def labels(cmu):
    """{clip: (frames, description, classes)} read straight from labels.tsv."""
    with open(cmu / "labels.tsv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return {r["clip"]: (int(r["frames"]), r["cmu_description"], set(r["classes"].split(","))) for r in rows}


def fresh_scene(cmu, cache_base):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bpy.context.scene.motion_index
    settings.library_path = str(cmu / "asfamc")
    settings.cache_path = str(cache_base)
    settings.technique = TECHNIQUE
    return settings


def import_clip(amc):
    before = set(bpy.data.objects)
    assert bpy.ops.import_anim.asf_amc(filepath=str(amc)) == {"FINISHED"}
    (obj,) = [o for o in bpy.data.objects if o not in before]
    return obj


def push_to_strip(obj):
    """The imported action as a selected strip on its own track (what an animator works with)."""
    adt = obj.animation_data
    action = adt.action
    track = adt.nla_tracks.new()
    track.name = "walk"
    strip = track.strips.new(action.name, int(action.frame_range[0]), action)
    adt.action = None
    strip.select = True
    return track, strip


def nla_state(obj):
    adt = obj.animation_data
    if adt is None:
        return None
    return (adt.action.name if adt.action else None,
            [(t.name, t.mute, t.is_solo, [(s.name, s.action.name if s.action else None, s.frame_start, s.frame_end,
                                           s.action_frame_start, s.action_frame_end, s.blend_type)
                                          for s in t.strips]) for t in adt.nla_tracks])


def root_world(obj, frame):
    """Blender's own evaluation: the root bone head in world space at a scene frame."""
    bpy.context.scene.frame_set(frame)
    pb = obj.pose.bones["root"]
    return obj.matrix_world @ pb.head


def hips_yaw(obj, frame):
    """Heading of the hip line (left femur head to right femur head) after Blender evaluates."""
    bpy.context.scene.frame_set(frame)
    m = obj.matrix_world
    d = m @ obj.pose.bones["rfemur"].head - m @ obj.pose.bones["lfemur"].head
    return math.atan2(d.y, d.x)


def angle_diff(a, b):
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


def classes_of(settings, labels, n):
    return [labels[r.clip][2] for r in list(settings.results)[:n]]


def test_whole_flow(cmu, amc_path, registered, cache_base, labels, tmp_path):
    settings = fresh_scene(cmu, cache_base)
    arm = import_clip(amc_path("35_01"))
    arm.location = (1.0, 2.0, 0.0)  # placed and turned in the scene: preview alignment must follow
    arm.rotation_euler = (0.0, 0.0, math.radians(90))
    walk_track, walk_strip = push_to_strip(arm)

    # build (synchronous path: bpy.app.background)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    n_files = sum(1 for _ in (cmu / "asfamc").rglob("*.amc"))
    assert settings.index_clips == n_files == len(labels)
    assert settings.index_frames == sum(v[0] for v in labels.values())
    assert settings.index_changed == 0 and settings.index_built

    # find similar from the selected strip
    settings.query_source = "STRIP"
    settings.top_k = 10
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    results = list(settings.results)
    assert len(results) == 10
    assert "35_01" not in [r.clip for r in results]  # the query's own clip is left out
    top5 = classes_of(settings, labels, 5)
    assert sum("walk" in c for c in top5) >= 4, top5
    assert settings.splice_target == arm

    res_obj = settings.results_object
    assert res_obj is not None and res_obj != arm
    tracks = res_obj.animation_data.nla_tracks
    assert len(tracks) == 10 and res_obj.animation_data.action is None
    assert [t.name for t in reversed(tracks)] == [r.track_name for r in results]  # rank 1 on top
    for r in results:
        track = tracks[r.track_name]
        assert track.mute
        (strip,) = track.strips
        assert os.path.basename(strip.action["source_path"]) == f"{r.clip}.amc"
        frames, description, _ = labels[r.clip]
        assert r.description == description
        assert 1 <= r.start < r.end <= frames
        # imported at the clip's own 120 frames/s from frame 1: action frame == file frame
        assert strip.action_frame_start == pytest.approx(r.start)
        assert strip.action_frame_end == pytest.approx(r.end)
        assert strip.frame_start == pytest.approx(walk_strip.frame_start)
    # each matched clip is imported once: searching again reuses the actions
    n_actions = len(bpy.data.actions)
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert len(bpy.data.actions) == n_actions

    # preview one result, then stop: the scene is as before
    scene = bpy.context.scene
    scene.frame_set(50)
    res_obj = settings.results_object
    before = (scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end, scene.frame_current,
              nla_state(res_obj), [list(r) for r in res_obj.matrix_world], nla_state(arm))
    settings.align_preview = True
    assert bpy.ops.motion_index.preview(index=2) == {"FINISHED"}
    track = res_obj.animation_data.nla_tracks[settings.results[2].track_name]
    strip = track.strips[0]
    assert track.is_solo and not track.mute
    assert all(t.mute for t in res_obj.animation_data.nla_tracks if t != track)
    assert scene.use_preview_range
    assert (scene.frame_preview_start, scene.frame_preview_end) == (int(strip.frame_start), math.ceil(strip.frame_end))
    assert scene.frame_current == int(strip.frame_start)
    # aligned: the result's root starts where the query's root is, facing the same way
    start = int(strip.frame_start)
    q, r = root_world(arm, start), root_world(res_obj, start)
    assert math.hypot(q.x - r.x, q.y - r.y) < 1e-3
    assert angle_diff(hips_yaw(arm, start), hips_yaw(res_obj, start)) < math.radians(10)
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    after = (scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end, scene.frame_current,
             nla_state(res_obj), [list(r) for r in res_obj.matrix_world], nla_state(arm))
    assert after == before
    # choosing a row in the list previews it (auto preview), stopping restores again
    settings.results_index = 1
    assert settings.preview_state and res_obj.animation_data.nla_tracks[settings.results[1].track_name].is_solo
    name = res_obj.name
    res_obj.name = "renamed during the preview"   # Stop Preview still finds the armature it moved
    assert bpy.ops.motion_index.stop_preview() == {"FINISHED"}
    assert nla_state(res_obj) == before[4] and [list(r) for r in res_obj.matrix_world] == before[5]
    res_obj.name = name

    # splice result 0 onto the 35_01 armature at frame 200
    scene.frame_set(200)
    settings.splice_part = "all"
    settings.blend_type = "REPLACE"
    settings.blend_in, settings.blend_out = 0.0, 4.0
    settings.align_root = True
    nla_before = nla_state(arm)
    walk_root_200 = root_world(arm, 200)
    bpy.ops.ed.undo_push(message="before splice")
    assert bpy.ops.motion_index.splice(index=0) == {"FINISHED"}
    best = settings.results[0]
    best_clip = best.clip
    adt = arm.animation_data
    assert [t.name for t in adt.nla_tracks][:-1] == [t[0] for t in nla_before[1]]  # old tracks kept, new on top
    assert nla_state(arm)[1][:-1] == nla_before[1]
    new_track = adt.nla_tracks[-1]
    (new_strip,) = new_track.strips
    assert new_strip.frame_start == 200
    assert (new_strip.action_frame_start, new_strip.action_frame_end) == (best.start, best.end)
    assert new_strip.frame_end == pytest.approx(200 + best.end - best.start)
    assert new_strip.blend_type == "REPLACE" and new_strip.blend_out == 4.0
    assert os.path.basename(new_strip.action["source_path"]) == f"{best.clip}.amc"
    assert new_strip.action != res_obj.animation_data.nla_tracks[best.track_name].strips[0].action  # derived copy
    # root aligned: at frame 200 the spliced root is where the walk's root was
    spliced_root = root_world(arm, 200)
    assert math.hypot(spliced_root.x - walk_root_200.x, spliced_root.y - walk_root_200.y) < 1e-3
    spliced_action = new_strip.action.name

    # undo the splice: the NLA is as before. The bpy module has no event loop, so the undo step an
    # operator with 'UNDO' pushes in the UI is pushed here by hand after it.
    bpy.ops.ed.undo_push(message="splice")
    assert bpy.ops.ed.undo() == {"FINISHED"}
    arm = bpy.data.objects["35"]
    assert nla_state(arm) == nla_before
    assert spliced_action not in bpy.data.actions

    # splice again (redo), save, reopen: strips intact
    assert bpy.ops.ed.redo() == {"FINISHED"}
    arm = bpy.data.objects["35"]
    spliced = nla_state(arm)
    assert len(spliced[1]) == len(nla_before[1]) + 1
    path = str(tmp_path / "flow.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    arm = bpy.data.objects["35"]
    assert nla_state(arm) == spliced
    settings = bpy.context.scene.motion_index
    assert len(settings.results) == 10 and settings.results[0].clip == best_clip
    assert len(settings.results_object.animation_data.nla_tracks) == 10


def _copy_keys(dst_action, src_action, offset):
    """Overwrite every key value of dst with src's values ``offset`` frames later (same curves)."""
    from motion_index.operators import anim_compat as ac
    src = {(fc.data_path, fc.array_index): fc for fc in ac.fcurves(src_action)}
    changed = 0
    for fc in ac.fcurves(dst_action):
        other = src.get((fc.data_path, fc.array_index))
        if other is None:
            continue
        n = len(fc.keyframe_points)
        for k, point in enumerate(fc.keyframe_points):
            point.co.y = other.keyframe_points[min(offset + k, len(other.keyframe_points) - 1)].co.y
        fc.update()
        changed += n
    return changed


def test_edited_action_follows_the_edit(cmu, amc_path, registered, cache_base, labels):
    settings = fresh_scene(cmu, cache_base)
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}  # reuses the cache built above
    # a library clip and frame range as the query (no armature needed)
    settings.query_source = "CLIP"
    settings.query_clip, settings.query_start, settings.query_end = "35_01", 1, 240
    settings.top_k = 5
    bpy.context.scene.frame_start = 11
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert sum("walk" in c for c in classes_of(settings, labels, 5)) >= 4
    assert "35_01" not in [r.clip for r in settings.results]
    tracks = settings.results_object.animation_data.nla_tracks
    assert all(t.strips[0].frame_start == 11 for t in tracks)
    # results are imported at the scene's rate (the factory scene: 24 frames/s), so they play in
    # step with it: file frame f is action frame 1 + (f - 1) * 24 / 120
    render = bpy.context.scene.render
    assert render.fps / render.fps_base == 24
    for r in settings.results:
        strip = tracks[r.track_name].strips[0]
        assert strip.action["frame_rate"] == pytest.approx(24)
        assert strip.action_frame_start == pytest.approx(1 + (r.start - 1) * 24 / 120, abs=1e-4)
        assert strip.action_frame_end == pytest.approx(1 + (r.end - 1) * 24 / 120, abs=1e-4)

    walk = import_clip(amc_path("35_01"))
    salsa = import_clip(amc_path("60_01"))
    bpy.context.view_layer.objects.active = walk
    settings.query_source = "ACTION"
    settings.top_k = 5
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert sum("walk" in c for c in classes_of(settings, labels, 5)) >= 4

    # a small edit (a few root keys moved) still searches, and still finds walks
    from motion_index.operators import anim_compat as ac
    action = walk.animation_data.action
    root_z = ac.find_fcurve(ac.fcurves(action), 'pose.bones["root"].location', 1)
    for point in list(root_z.keyframe_points)[100:110]:
        point.co.y += 0.05
    root_z.update()
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    assert sum("walk" in c for c in classes_of(settings, labels, 5)) >= 4

    # turn the walk into salsa: copy 60_01's keys (from its frame 601, the salsa query of queries.tsv)
    assert _copy_keys(action, salsa.animation_data.action, 600) > 0
    assert bpy.ops.motion_index.search() == {"FINISHED"}
    classes = classes_of(settings, labels, 5)
    # the clip the keys came from ranks first, salsa dominates, the walks are gone
    assert settings.results[0].clip == "60_01"
    assert sum("dance_salsa" in c for c in classes) >= 3, classes
    assert sum("walk" in c for c in classes) <= 1, classes
    assert "35_01" not in [r.clip for r in settings.results]


def test_root_transform_matches_blender_evaluation(cmu, amc_path, registered, cache_base):
    """Turning/moving an action's root (used by splice alignment) as Blender then evaluates it:
    every evaluated root position p becomes Rz (p - pivot) + pivot + offset, the hips turn by the
    same angle, and the rest of the body follows rigidly (bone distances to the root unchanged)."""
    from mathutils import Matrix, Vector
    from motion_index.operators import root_motion
    fresh_scene(cmu, cache_base)
    arm = import_clip(amc_path("35_01"))
    action = arm.animation_data.action
    frames = (1, 120, 300)
    before = {f: (root_world(arm, f).copy(), hips_yaw(arm, f), (arm.pose.bones["lhand"].head - arm.pose.bones["root"].head).length)
              for f in frames}
    pivot = before[1][0]
    turn, offset = math.radians(70), Vector((1.0, -2.0, 0.0))
    root_motion.transform_root(arm, action, turn, list(pivot), list(offset))
    rz = Matrix.Rotation(turn, 3, "Z")
    for f in frames:
        p, yaw, reach = before[f]
        expected = rz @ (p - pivot) + pivot + offset
        assert (root_world(arm, f) - expected).length < 1e-4, f
        assert angle_diff(hips_yaw(arm, f), yaw + turn) < 1e-3, f
        assert (arm.pose.bones["lhand"].head - arm.pose.bones["root"].head).length == pytest.approx(reach, abs=1e-5)
