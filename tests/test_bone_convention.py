"""The importer's Blender-free maths (io_amc.bone_convention), without bpy.

The key arrays an action gets (rest matrices, pose quaternions, root locations) are evaluated with
Blender's own armature formula written out in numpy: a pose bone's matrix is
``parent.matrix @ parent.rest^-1 @ rest @ basis``; its head must land on the joint position that
io_amc's forward kinematics gives (its parent joint's end point), frame by frame. (tests/test_import_blender.py checks the same
against Blender's evaluated armature.)"""

import numpy as np
import pytest

from motion_index.io_amc import load_clip
from motion_index.io_amc.bone_convention import BlenderRest, convention_k, parse, prepare_clip
from motion_index.io_amc.kinematics import forward_kinematics
from motion_index.io_amc.rotations import quat_to_matrix

MM = 1e-3


def test_convention_k_is_a_signed_permutation_towards_the_bone():
    rng = np.random.default_rng(2)
    for _ in range(200):
        axes = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        direction = rng.normal(size=3)
        k = convention_k(axes, direction)
        assert np.allclose(k @ k.T, np.eye(3)) and np.isclose(np.linalg.det(k), 1.0)
        assert set(np.abs(k).ravel()) <= {0.0, 1.0}
        local = axes.T @ direction  # the bone direction in the joint's frame
        # the bone's own Y axis (K^-1 y) is the frame axis nearest to the bone, pointing its way
        y = k.T @ np.array([0.0, 1.0, 0.0])
        best = np.argmax(np.abs(local))
        assert np.abs(y[best]) == 1.0 and np.sign(y[best]) == np.sign(local[best])


def blender_heads(brest, quats, root_loc):
    """Heads (F, J, 3) of every pose bone by Blender's armature evaluation, in numpy."""
    n = len(brest.names)
    rest = np.zeros((n, 4, 4))
    rest[:, :3, :3], rest[:, :3, 3], rest[:, 3, 3] = brest.p, brest.heads, 1.0
    parents = brest.rest.parents
    frames = len(quats)
    basis = np.tile(np.eye(4), (frames, n, 1, 1))
    basis[:, :, :3, :3] = quat_to_matrix(quats)
    basis[:, 0, :3, 3] = root_loc
    pose = np.zeros((frames, n, 4, 4))
    for j in range(n):  # parents come before children
        local = rest[j] @ basis[:, j]
        if parents[j] < 0:
            pose[:, j] = local
        else:
            p = parents[j]
            pose[:, j] = pose[:, p] @ np.linalg.inv(rest[p]) @ local
    return pose[:, :, :3, 3]


@pytest.mark.parametrize("clip", ["35_01", "60_01", "131_03"])
def test_key_arrays_put_every_head_on_its_joint(amc_path, clip):
    c = load_clip(amc_path(clip)).sliced(1, 60)
    scale = c.skeleton.meters_per_unit
    brest = BlenderRest(c.rest, scale)
    ends, _ = forward_kinematics(c.rest, c.translation, c.rotations, scale, blender=True)
    parents = c.rest.parents.copy()
    parents[0] = 0
    want = ends[:, parents]  # a bone starts at its parent joint's end point; the root bone at the root
    got = blender_heads(brest, brest.pose_quats(c.rotations), brest.root_locations(c.translation))
    assert np.abs(got - want).max() < 1e-3 * MM


def test_prepared_channels_are_the_same_arrays(amc_path):
    """prepare_clip writes root location and one quaternion per animated joint, from the same maths;
    Euler mode keeps the AMC's own angles, one channel per rotation dof."""
    asf = amc_path("35_01").parent / "35.asf"
    skeleton, [(clip, motion)] = parse(asf, [amc_path("35_01")])
    brest = BlenderRest(clip.rest, skeleton.meters_per_unit)
    quat = prepare_clip(clip, motion, brest, clip.fps, "QUATERNION")
    channels = {(path, i): values for path, i, _, values in quat.channels}
    assert np.allclose(np.stack([channels['pose.bones["root"].location', i] for i in range(3)], 1),
                       brest.root_locations(clip.translation))
    q = brest.pose_quats(clip.rotations)
    j = clip.rest.names.index("lfemur")
    assert np.allclose(np.stack([channels['pose.bones["lfemur"].rotation_quaternion', i] for i in range(4)], 1),
                       q[:, j])
    euler = prepare_clip(clip, motion, brest, clip.fps, "EULER")
    dofs = sum(len(d) for j, d in enumerate(clip.rest.dofs) if d and clip.rest.names[j] in motion.channels)
    assert sum(1 for path, *_ in euler.channels if path.endswith("rotation_euler")) == dofs
    half = prepare_clip(clip, motion, brest, clip.fps / 2, "QUATERNION")
    assert half.n_frames == (clip.frame_count + 1) // 2 and half.source_frames == clip.frame_count
