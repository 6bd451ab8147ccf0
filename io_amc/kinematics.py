"""Forward kinematics over all frames at once, in quaternions (no per-frame loops)."""

import numpy as np

from .rotations import matrix_to_quat, quat_conjugate, quat_multiply, rotate_vectors
from .skeleton import Y_UP_TO_Z_UP

G_QUAT = matrix_to_quat(Y_UP_TO_Z_UP)


def world_quaternions(rest, rotations):
    """World rotations (frames, joints, 4) from the dof rotations M of every joint.

    Composes L = C M C^-1 down the hierarchy (parents come before children).
    """
    qc = matrix_to_quat(rest.axes)
    local = quat_multiply(quat_multiply(qc[None], rotations), quat_conjugate(qc)[None])
    world = np.empty_like(local)
    world[:, 0] = local[:, 0]
    for j in range(1, len(rest)):
        world[:, j] = quat_multiply(world[:, rest.parents[j]], local[:, j])
    return world


def joint_positions(rest, translation, world):
    """End point of every joint (root: its position) per frame, CMU units, Y-up."""
    pos = np.empty(world.shape[:2] + (3,))
    pos[:, 0] = translation
    for j in range(1, len(rest)):
        pos[:, j] = pos[:, rest.parents[j]] + rotate_vectors(world[:, j], rest.offsets[j])
    return pos


def to_blender_positions(pos, scale):
    """CMU Y-up units to Blender Z-up at ``scale`` meters per unit."""
    return scale * (pos @ Y_UP_TO_Z_UP.T)


def to_blender_quaternions(world):
    """World rotations from Y-up to Z-up axes: G W G^-1."""
    return quat_multiply(quat_multiply(G_QUAT, world), quat_conjugate(G_QUAT))


def forward_kinematics(rest, translation, rotations, scale=1.0, blender=True):
    """Positions (frames, joints, 3) and world quaternions (frames, joints, 4).

    ``rotations`` are the dof quaternions M per joint; ``blender`` converts to Z-up.
    """
    world = world_quaternions(rest, np.asarray(rotations, dtype=np.float64))
    pos = joint_positions(rest, np.asarray(translation, dtype=np.float64), world)
    if blender:
        return to_blender_positions(pos, scale), to_blender_quaternions(world)
    return scale * pos, world
