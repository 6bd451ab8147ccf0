"""Forward kinematics over all frames at once."""

import numpy as np

from .rotations import matrix_to_quat, quat_to_matrix
from .skeleton import Y_UP_TO_Z_UP


def world_matrices(rest, local):
    """World rotations (frames, joints, 3, 3) from per-joint dof rotations M.

    ``local[:, j]`` is M of joint j in its own axis frame; the world rotation composes
    L = C M C^-1 down the hierarchy (parents come before children).
    """
    c = rest.axes
    lw = c[None] @ local @ np.swapaxes(c, -1, -2)[None]
    world = np.empty_like(lw)
    world[:, 0] = lw[:, 0]
    for j in range(1, len(rest)):
        world[:, j] = world[:, rest.parents[j]] @ lw[:, j]
    return world


def joint_positions(rest, translation, world):
    """End point of every joint (root: its position) per frame, CMU units, Y-up."""
    n_frames = len(translation)
    pos = np.empty((n_frames, len(rest), 3))
    pos[:, 0] = translation
    for j in range(1, len(rest)):
        pos[:, j] = pos[:, rest.parents[j]] + world[:, j] @ rest.offsets[j]
    return pos


def to_blender_positions(pos, scale):
    """CMU Y-up units to Blender Z-up at ``scale`` meters per unit."""
    return scale * (pos @ Y_UP_TO_Z_UP.T)


def to_blender_rotations(world):
    """World rotation matrices from Y-up to Z-up axes: G W G^-1."""
    g = Y_UP_TO_Z_UP
    return g @ world @ g.T


def forward_kinematics(rest, translation, rotations, scale=1.0, blender=True):
    """Positions (frames, joints, 3) and world quaternions (frames, joints, 4).

    ``rotations`` are the dof quaternions M per joint; ``blender`` converts to Z-up.
    """
    world = world_matrices(rest, quat_to_matrix(rotations))
    pos = joint_positions(rest, translation, world)
    if blender:
        return to_blender_positions(pos, scale), matrix_to_quat(to_blender_rotations(world))
    return scale * pos, matrix_to_quat(world)
