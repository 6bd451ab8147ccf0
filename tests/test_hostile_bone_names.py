"""Issue 11 item 9: any bone name Blender can hold animates (data paths escape ``"`` and ``\\``),
in quaternion and Euler mode, and the F-curves map back to their bones."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from motion_index.operators import anim_compat as ac  # noqa: E402
from motion_index.operators import importer, root_motion  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]
ODD = {"lfemur": 'lfe"]mur', "ltibia": "lti\\bia", "rfemur": 'r"fe\\"m]ur'}


def renamed(cmu, folder):
    """Subject 07 and clip 07_09 with three bones renamed to names that need escaping."""
    asf = (cmu / "asfamc" / "07" / "07.asf").read_text()
    amc = (cmu / "asfamc" / "07" / "07_09.amc").read_text()
    for old, new in ODD.items():
        asf = asf.replace(f" {old}", f" {new}").replace(f"{old} ", f"{new} ")
        amc = "\n".join(new + line[len(old):] if line.startswith(old + " ") else line for line in amc.split("\n"))
    (folder / "07.asf").write_text(asf)
    (folder / "07_09.amc").write_text(amc)
    return folder / "07.asf", folder / "07_09.amc"


def heads(obj, frame):
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    return {b.name: np.array(ev.matrix_world @ b.head) for b in ev.pose.bones}


@pytest.mark.parametrize("mode", ["QUATERNION", "EULER"])
def test_bones_with_quotes_and_backslashes_animate(cmu, tmp_path, mode):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    asf, amc = renamed(cmu, tmp_path)
    ref_obj, _ = importer.import_clips(bpy.context, cmu / "asfamc" / "07" / "07.asf",
                                       [cmu / "asfamc" / "07" / "07_09.amc"], rotation_mode=mode)
    obj, (action,) = importer.import_clips(bpy.context, asf, [amc], rotation_mode=mode)
    assert set(ODD.values()) <= set(obj.pose.bones.keys())
    curves = list(ac.fcurves(action))
    animated = {root_motion.bone_of(fc.data_path) for fc in curves}
    assert set(ODD.values()) <= animated  # bone_of reads the escaped names back
    for fc in curves:
        obj.path_resolve(fc.data_path)  # raises ValueError for a path that does not resolve
    for frame in (1, 60, 120):
        want, got = heads(ref_obj, frame), heads(obj, frame)
        for old, new in ODD.items():  # the children of the renamed bones move as in the original
            assert np.allclose(got[new], want[old], atol=1e-6), (frame, new)
        assert np.allclose(got["lfoot"], want["lfoot"], atol=1e-6) and np.allclose(got["rfoot"], want["rfoot"], atol=1e-6)
