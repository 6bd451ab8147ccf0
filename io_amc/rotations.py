"""Rotation helpers vectorised over leading axes; quaternions are (w, x, y, z) as in Blender."""

import numpy as np

_AXIS = {"x": 0, "y": 1, "z": 2}


def axis_rotation(axis, angles):
    """Rotation matrices (..., 3, 3) about one coordinate axis by ``angles`` radians."""
    angles = np.asarray(angles, dtype=np.float64)
    c, s = np.cos(angles), np.sin(angles)
    m = np.zeros(angles.shape + (3, 3))
    i = _AXIS[axis.lower()]
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., k, j] = s
    m[..., j, k] = -s
    return m


def euler_matrix(angles, order):
    """Fixed-axis rotations applied in ``order``: order 'XYZ' gives Rz @ Ry @ Rx.

    ``angles[..., n]`` is the angle about ``order[n]``; order may be shorter than 3.
    """
    angles = np.asarray(angles, dtype=np.float64)
    m = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for n, axis in enumerate(order):
        m = axis_rotation(axis, angles[..., n]) @ m
    return m


def matrix_to_quat(m):
    """Unit quaternions (..., 4) from rotation matrices (..., 3, 3), w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    t = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    choice = np.argmax(np.concatenate([t[:, None], diag], axis=1), axis=1)
    q = np.empty((len(m), 4))
    # case trace largest
    c = choice == 0
    s = np.sqrt(np.maximum(t[c] + 1.0, 0)) * 2
    q[c, 0] = 0.25 * s
    q[c, 1] = (m[c, 2, 1] - m[c, 1, 2]) / s
    q[c, 2] = (m[c, 0, 2] - m[c, 2, 0]) / s
    q[c, 3] = (m[c, 1, 0] - m[c, 0, 1]) / s
    for axis in range(3):
        c = choice == axis + 1
        i, j, k = axis, (axis + 1) % 3, (axis + 2) % 3
        s = np.sqrt(np.maximum(1.0 + m[c, i, i] - m[c, j, j] - m[c, k, k], 0)) * 2
        q[c, 0] = (m[c, k, j] - m[c, j, k]) / s
        q[c, 1 + i] = 0.25 * s
        q[c, 1 + j] = (m[c, j, i] + m[c, i, j]) / s
        q[c, 1 + k] = (m[c, k, i] + m[c, i, k]) / s
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(shape + (4,))


def quat_to_matrix(q):
    """Rotation matrices (..., 3, 3) from quaternions (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def quat_multiply(a, b):
    """Hamilton product a * b over broadcast leading axes."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q):
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., 1:] *= -1
    return q


def make_continuous(q, axis=0):
    """Flip signs along ``axis`` (frames) so consecutive quaternions have a positive dot."""
    q = np.moveaxis(np.array(q, dtype=np.float64, copy=True), axis, 0)
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def slerp(a, b, t):
    """Spherical interpolation between unit quaternions a and b (short way), t broadcast."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-8
    safe = np.where(small, 1.0, sin)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def quat_angle(a, b):
    """Geodesic angle (radians, 0..pi) between rotations a and b, sign-invariant."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def rotate_vectors(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def euler_quat(angles, order):
    """Quaternion form of :func:`euler_matrix` (fixed axes applied in ``order``), w >= 0."""
    angles = np.asarray(angles, dtype=np.float64)
    q = np.zeros(angles.shape[:-1] + (4,))
    q[..., 0] = 1.0
    for n, axis in enumerate(order):
        half = 0.5 * angles[..., n]
        r = np.zeros_like(q)
        r[..., 0] = np.cos(half)
        r[..., 1 + _AXIS[axis.lower()]] = np.sin(half)
        q = quat_multiply(r, q)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)
