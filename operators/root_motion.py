"""Root position and heading of an action on an armature, and moving/turning an action's root.

Used to align results with the query (preview) and a spliced segment with the strip before it.
Everything is in armature space and read straight from the F-curves (no scene evaluation):
a parentless root bone's pose head is ``head_rest + R_rest @ location`` and its rotation relative to
rest, in armature axes, is ``R_rest R(pose) R_rest^T``. The heading is the yaw of that rotation
applied to a horizontal reference axis (-Y); only differences of headings are ever used, so the
choice of axis does not matter as long as the pelvis stays near upright.
"""

import math
import re

import numpy as np

from ..io_amc.bone_convention import bone_path
from ..io_amc.rotations import euler_matrix, matrix_to_quat, quat_multiply, quat_to_matrix
from . import anim_compat as ac
from .state import SceneError

FORWARD = np.array([0.0, -1.0, 0.0])
_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def bone_of(data_path):
    """The bone name an F-curve data path animates (None for object-level channels)."""
    m = _BONE_PATH.match(data_path)
    return re.sub(r"\\(.)", r"\1", m.group(1)) if m else None


def root_bone(obj):
    """The armature's root bone name: ``root`` when present, else its first parentless bone."""
    bones = obj.data.bones
    if "root" in bones:
        return "root"
    for b in bones:
        if b.parent is None:
            return b.name
    return None


def _rest(obj, bone):
    m = np.array(obj.data.bones[bone].matrix_local, dtype=np.float64)
    return m[:3, :3], m[:3, 3]


def _curves(action, bone, slot=None):
    curves = ac.fcurves(action, slot)
    path = bone_path(bone)
    loc = [ac.find_fcurve(curves, path + ".location", i) for i in range(3)]
    quat = [ac.find_fcurve(curves, path + ".rotation_quaternion", i) for i in range(4)]
    euler = [ac.find_fcurve(curves, path + ".rotation_euler", i) for i in range(3)]
    return loc, quat, euler


def has_root_motion(obj, action, slot=None):
    bone = root_bone(obj)
    if bone is None:
        return False
    loc, _, _ = _curves(action, bone, slot)
    return any(fc is not None for fc in loc)


def _sample(curves, frames, default):
    out = np.empty((len(frames), len(curves)))
    for i, fc in enumerate(curves):
        out[:, i] = ac.sample_fcurve(fc, frames) if fc is not None else default[i]
    return out


def _rotation_mode(obj, bone):
    return obj.pose.bones[bone].rotation_mode


def _pose_rotations(obj, bone, quat, euler, frames):
    """Pose rotation matrices (N, 3, 3) of the bone at frames."""
    mode = _rotation_mode(obj, bone)
    if mode == "QUATERNION":
        q = _sample(quat, frames, (1.0, 0.0, 0.0, 0.0))
        q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
        return quat_to_matrix(q)
    if mode in EULER_ORDERS:
        e = _sample(euler, frames, (0.0, 0.0, 0.0))
        return euler_matrix(e[:, ["XYZ".index(a) for a in mode]], mode)
    return np.broadcast_to(np.eye(3), (len(frames), 3, 3)).copy()  # axis-angle: treated as rest


def root_pose(obj, action, frames, slot=None):
    """(positions (N, 3), headings (N,) radians) of the root in armature space at action frames."""
    frames = np.atleast_1d(np.asarray(frames, dtype=np.float64))
    bone = root_bone(obj)
    if bone is None:
        raise SceneError(f"armature {obj.name!r} has no bones")
    r_rest, head = _rest(obj, bone)
    loc, quat, euler = _curves(action, bone, slot)
    positions = head + _sample(loc, frames, (0.0, 0.0, 0.0)) @ r_rest.T
    rel = r_rest @ _pose_rotations(obj, bone, quat, euler, frames) @ r_rest.T
    f = rel @ FORWARD
    return positions, np.arctan2(f[:, 1], f[:, 0])


def yaw_matrix(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _key_frames(fc):
    n = len(fc.keyframe_points)
    co = np.empty(2 * n, dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(n, 2)


def _write_values(fc, values):
    """New key values; handles move with their keys (by the same change in value)."""
    co = _key_frames(fc)
    delta = values - co[:, 1]
    co[:, 1] = values
    fc.keyframe_points.foreach_set("co", co.ravel())
    for name in ("handle_left", "handle_right"):
        h = np.empty(2 * len(co), dtype=np.float32)
        fc.keyframe_points.foreach_get(name, h)
        h = h.reshape(-1, 2)
        h[:, 1] += delta
        fc.keyframe_points.foreach_set(name, h.ravel())
    fc.update()


def transform_root(obj, action, yaw, pivot, offset, slot=None):
    """Turn the action's root motion by ``yaw`` about the vertical through ``pivot`` and move it by
    ``offset`` (armature space), editing the root's location and rotation keys in place.

    Every curve is rewritten at its own keys, with the other components sampled there, so curves
    keyed on different frames stay exact at their keys. Returns the number of curves changed.
    """
    bone = root_bone(obj)
    r_rest, head = _rest(obj, bone)
    rz = yaw_matrix(yaw)
    pivot = np.asarray(pivot, dtype=np.float64)
    offset = np.asarray(offset, dtype=np.float64)
    loc, quat, euler = _curves(action, bone, slot)
    # sample everything first: rewriting one curve must not change what the others read
    plans = []
    for i, fc in enumerate(loc):
        if fc is None or not len(fc.keyframe_points):
            continue
        frames = _key_frames(fc)[:, 0].astype(np.float64)
        p = head + _sample(loc, frames, (0.0, 0.0, 0.0)) @ r_rest.T
        p2 = (p - pivot) @ rz.T + pivot + offset
        plans.append((fc, ((p2 - head) @ r_rest)[:, i]))
    mode = _rotation_mode(obj, bone)
    k = r_rest.T @ rz @ r_rest  # R' = K R with R_rest R' = Rz R_rest R
    if mode == "QUATERNION":
        qk = matrix_to_quat(k)
        for i, fc in enumerate(quat):
            if fc is None or not len(fc.keyframe_points):
                continue
            frames = _key_frames(fc)[:, 0].astype(np.float64)
            q = _sample(quat, frames, (1.0, 0.0, 0.0, 0.0))
            plans.append((fc, quat_multiply(np.broadcast_to(qk, q.shape), q)[:, i]))
    elif mode in EULER_ORDERS:
        from mathutils import Euler, Matrix
        km = Matrix(k.tolist())
        for i, fc in enumerate(euler):
            if fc is None or not len(fc.keyframe_points):
                continue
            frames = _key_frames(fc)[:, 0].astype(np.float64)
            e = _sample(euler, frames, (0.0, 0.0, 0.0))
            out, prev = np.empty(len(frames)), None
            for n, angles in enumerate(e):  # mathutils per key: Euler roots are rare (import option)
                m = km @ Euler(angles.tolist(), mode).to_matrix()
                new = m.to_euler(mode, prev) if prev is not None else m.to_euler(mode)
                out[n], prev = new[i], new
            plans.append((fc, out))
    for fc, values in plans:
        _write_values(fc, values)
    return len(plans)
