"""Other labs' and tools' ASF/AMC through the Blender operator: HDM05 folders, metre skeletons
with the Auto scale, bones left out of the hierarchy, frame rates; heads checked against io_amc FK
of the original CMU clip each variant was written from."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from motion_index.io_amc import load_clip  # noqa: E402

import motion_index_test_variants as var  # noqa: E402  (loaded by conftest.py)

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]
MM = 1e-3


def heads_match(obj, ref_clip, frames=(1, 40, 117)):
    """Largest distance (m) between the evaluated bone heads and the FK heads of ``ref_clip``."""
    pos = ref_clip.positions()
    parents = ref_clip.rest.parents.copy()
    parents[0] = 0
    worst = 0.0
    for f in frames:
        bpy.context.scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        got = np.array([tuple(ev.matrix_world @ ev.pose.bones[n].head) for n in ref_clip.joint_names])
        worst = max(worst, float(np.abs(got - pos[f - 1, parents]).max()))
    return worst


def cmu_clip(cmu, clip):
    return load_clip(cmu / "asfamc" / clip.split("_")[0] / f"{clip}.amc")


@pytest.mark.parametrize("with_asfs", [False, True])
def test_hdm05_folder_each_motion_on_its_actor(cmu, tmp_path, empty, with_asfs, capfd):
    amcs = var.hdm05_folder(cmu, tmp_path / "HDM05")
    names = [p.name for p in amcs] + ([f"HDM_{a}.asf" for a in var.HDM_ACTORS] if with_asfs else [])
    result = bpy.ops.import_anim.asf_amc(directory=str(tmp_path / "HDM05"), files=[{"name": n} for n in names])
    assert result == {'FINISHED'}
    out = capfd.readouterr().out
    assert "HDM_bd_01-01_01_120: 120 frames/s (file name suffix _120)" in out
    assert sorted(o.name for o in bpy.data.objects) == sorted(f"HDM_{a}" for a in var.HDM_ACTORS)
    for path, clip_id in amcs.items():
        obj = bpy.data.objects["HDM_" + path.name.split("_")[1]]
        action = obj.animation_data.action
        assert action.name == path.stem and action["frame_rate"] == 120.0
        assert action["source_frame_rate"] == 120.0
        assert heads_match(obj, cmu_clip(cmu, clip_id)) < MM


def test_endorphin_metres_auto_and_file_units_warning(cmu, tmp_path, empty, capfd):
    asf, amc = var.endorphin_style(*var.cmu_text(cmu, "35_01"))
    (tmp_path / "Take_001.asf").write_text(asf)
    (tmp_path / "Take_001.amc").write_text(amc)
    ref = cmu_clip(cmu, "35_01")
    assert bpy.ops.import_anim.asf_amc(filepath=str(tmp_path / "Take_001.amc")) == {'FINISHED'}
    obj = bpy.data.objects["Take_001"]
    assert obj.data["motion_index_scale"] == 1.0
    assert heads_match(obj, ref) < MM
    out = capfd.readouterr().out
    assert "Warning" not in out
    assert "skeleton 'Take_001' read in metres, 1.71 m tall (its length 0.01 would make it 4.34 m)" in out
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_anim.asf_amc(filepath=str(tmp_path / "Take_001.amc"), scale_mode='METERS') == {'FINISHED'}
    obj = bpy.data.objects["Take_001"]
    assert obj.data["motion_index_scale"] == pytest.approx(2.54)
    out = capfd.readouterr().out
    warning = next(line for line in out.splitlines() if line.startswith("Warning"))
    assert "m tall at Scale 'File Units'" in warning and "Scale 'Auto' reads it in metres" in warning
    bpy.context.scene.frame_set(1)  # the giant is the same motion, 2.54 times larger
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    head = np.array(tuple(ev.matrix_world @ ev.pose.bones["head"].head))
    parents = ref.rest.parents
    assert np.abs(head - 2.54 * ref.positions()[0, parents[ref.joint_names.index("head")]]).max() < MM


def test_orphan_bone_warned_and_fps_from_documentation(cmu, tmp_path, empty, capfd):
    asf, amc, begins = var.with_orphan(*var.cmu_text(cmu, "35_01"))
    asf = asf.replace(":documentation", ":documentation fps:30", 1)
    (tmp_path / "35.asf").write_text(asf)
    (tmp_path / "35_01.amc").write_text(amc)
    assert bpy.ops.import_anim.asf_amc(filepath=str(tmp_path / "35_01.amc")) == {'FINISHED'}
    out = capfd.readouterr().out
    assert f"35.asf:{begins[0]}: bone 'extra' is in :bonedata but is not in :hierarchy" in out
    assert "35_01: 30 frames/s (35.asf line" in out
    obj = bpy.data.objects["35"]
    assert "extra" not in obj.data.bones and len(obj.data.bones) == 31
    action = obj.animation_data.action
    assert action["frame_rate"] == 30.0 and action["source_frame_rate"] == 30.0
    assert bpy.context.scene.render.fps == 30
    assert heads_match(obj, cmu_clip(cmu, "35_01")) < MM


@pytest.mark.parametrize("form", ["pose tool", "forced 3-DOF"])
def test_pose_tool_and_forced_3dof_import(cmu, tmp_path, empty, form, capfd):
    asf, amc = var.cmu_text(cmu, "35_01")
    if form == "pose tool":  # metres, kg, tabs, fps:30, children first
        asf, amc = var.in_units(asf, amc, "m", var.CMU_M)
        asf = var.pose_tool_style(asf)
    else:
        amc = var.forced_3dof(asf, amc)
    (tmp_path / "pose.asf").write_text(asf)
    (tmp_path / "take.amc").write_text(amc)
    for rotation in ('QUATERNION', 'EULER'):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        assert bpy.ops.import_anim.asf_amc(filepath=str(tmp_path / "take.amc"), rotation_mode=rotation) == {'FINISHED'}
        obj = bpy.data.objects["pose"]
        assert obj.data["motion_index_scale"] == pytest.approx(1.0 if form == "pose tool" else var.CMU_M)
        assert obj.animation_data.action["frame_rate"] == (30.0 if form == "pose tool" else 120.0)
        assert heads_match(obj, cmu_clip(cmu, "35_01")) < MM
    assert "Warning" not in capfd.readouterr().out


def test_build_index_reports_skeleton_warnings(cmu, tmp_path, empty, capfd):
    asf, amc, begins = var.with_orphan(*var.cmu_text(cmu, "09_06"))
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "09.asf").write_text(asf)
    (tmp_path / "lib" / "09_06.amc").write_text(amc)
    settings = bpy.context.scene.motion_index
    settings.library_path = str(tmp_path / "lib")
    settings.cache_path = str(tmp_path / "cache")
    settings.technique = "features"
    assert bpy.ops.motion_index.build_index() == {"FINISHED"}
    out = capfd.readouterr().out
    assert f"warning {tmp_path / 'lib' / '09.asf'}:{begins[0]}: bone 'extra'" in out
