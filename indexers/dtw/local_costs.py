"""Local cost matrices for DTW: pose against pose, every query frame against every library frame.

Both distances are written as matrix products so that a whole block of the library costs one
BLAS call (float32) plus a few elementwise passes:

* quaternions: the thesis's geodesic distance  sum_b w_b 2/pi arccos|q_b . q'_b|  (section 4.2.2)
  and its chordal form  sum_b w_b (1 - (q_b . q'_b)^2) = sum_b w_b sin^2(theta_b), which equals
  ||R_b - R'_b||_F^2 / 8 and is exactly one matrix product through the embedding q -> q q^T;
* point clouds: Kovar and Gleicher's windowed 3-D point cloud distance (thesis eq. 4.1-4.4), the
  minimum over a rotation about the vertical axis and a ground-plane shift, in closed form.
  Blender is Z-up: the rotation is about z and the shift is in the x, y plane.

Weights always sum to 1, so a quaternion cost lies in [0, 1] and a point cloud cost is a
weighted root mean square distance in meters.
"""

import numpy as np
from ...io_amc.errors import ParameterError

HALF_PI_INV = 2.0 / np.pi


# ---------------------------------------------------------------------------- quaternions

def normalise_weights(w):
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 1 or not len(w) or np.any(w < 0) or w.sum() <= 0:
        raise ParameterError("weights must be a non-empty 1-D array of non-negative numbers, not all 0")
    return w / w.sum()


def geodesic_plain(qa, qb, weights):
    """sum_b w_b 2/pi arccos|qa_b . qb_b| for (n, J, 4) against (m, J, 4): (n, m), float64.

    One joint at a time, straight from the definition (the reference for the fast forms)."""
    w = normalise_weights(weights)
    out = np.zeros((len(qa), len(qb)))
    for b in range(qa.shape[1]):
        dots = np.abs(np.asarray(qa[:, b], np.float64) @ np.asarray(qb[:, b], np.float64).T)
        out += w[b] * HALF_PI_INV * np.arccos(np.clip(dots, 0.0, 1.0))
    return out


def geodesic(qa, qb, weights, out=None):
    """Fast :func:`geodesic_plain`: all joints' dot products in one batched product, float32."""
    w = normalise_weights(weights).astype(np.float32)
    a = np.ascontiguousarray(np.moveaxis(np.asarray(qa, np.float32), 1, 0))     # (J, n, 4)
    b = np.ascontiguousarray(np.asarray(qb, np.float32).transpose(1, 2, 0))     # (J, 4, m)
    dots = np.abs(np.matmul(a, b))                                               # (J, n, m)
    np.minimum(dots, 1.0, out=dots)
    np.arccos(dots, out=dots)
    res = np.tensordot(w * np.float32(HALF_PI_INV), dots, axes=(0, 0))
    if out is not None:
        out[...] = res
        return out
    return res


def quat_embedding(q, weights=None):
    """(F, J, 4) unit quaternions -> (F, 10 J) float32 vectors e with e(q) . e(q') = sum w (q . q')^2.

    The 10 entries per joint are the upper triangle of q q^T, off-diagonal ones times sqrt 2;
    ``weights`` (summing to 1) are folded in as sqrt(w)."""
    q = np.asarray(q, np.float64)
    iu = np.triu_indices(4)
    scale = np.where(iu[0] == iu[1], 1.0, np.sqrt(2.0))
    e = q[..., iu[0]] * q[..., iu[1]] * scale                                    # (F, J, 10)
    if weights is not None:
        e = e * np.sqrt(normalise_weights(weights))[None, :, None]
    return e.reshape(len(q), -1).astype(np.float32)


def chordal_plain(qa, qb, weights):
    """sum_b w_b (1 - (qa_b . qb_b)^2) from the definition, float64 (n, m)."""
    w = normalise_weights(weights)
    out = np.zeros((len(qa), len(qb)))
    for b in range(qa.shape[1]):
        dots = np.asarray(qa[:, b], np.float64) @ np.asarray(qb[:, b], np.float64).T
        out += w[b] * (1.0 - dots ** 2)
    return out


def chordal_from_embeddings(ea, eb, out=None):
    """Chordal cost from weighted embeddings (:func:`quat_embedding`): 1 - ea @ eb.T, clamped at 0."""
    out = np.matmul(ea, eb.T, out=out)
    np.subtract(np.float32(1.0), out, out=out)
    np.maximum(out, 0.0, out=out)
    return out


def chordal(qa, qb, weights):
    """Fast :func:`chordal_plain`: one matrix product."""
    return chordal_from_embeddings(quat_embedding(qa, weights), quat_embedding(qb, weights))


# ---------------------------------------------------------------------------- point clouds

def window_clouds(positions, rho, step=1):
    """(F, J, 3) positions -> (F, (2 rho + 1) J, 3): each frame with rho frames either side,
    ``step`` frames apart (frames i - rho step, ..., i, ..., i + rho step), the clip's first and
    last frames repeated at its ends (a window never leaves its clip)."""
    p = np.asarray(positions)
    f = len(p)
    idx = np.clip(np.arange(f)[:, None] + step * np.arange(-rho, rho + 1)[None, :], 0, f - 1)
    return p[idx].reshape(f, -1, 3)


def cloud_weights(joint_weights, rho):
    """Point weights of a window: the joint weights repeated over the 2 rho + 1 frames, sum 1."""
    return normalise_weights(np.tile(normalise_weights(joint_weights), 2 * rho + 1))


def optimal_alignment(p, q, w):
    """Kovar-Gleicher: rotation theta about z and shift (tx, ty) minimising
    sum_i w_i ||p_i - (R_theta q_i + t)||^2 for clouds p, q (K, 3) and weights w (sum 1).

    Closed form (thesis eq. 4.2-4.4 written for z up; the thesis's denominator sign is a typo:
    it is sum w (x x' + y y') - (x_bar x_bar' + y_bar y_bar')). Returns theta, (tx, ty), cost."""
    w = normalise_weights(w)
    x, y = p[:, 0], p[:, 1]
    xq, yq = q[:, 0], q[:, 1]
    xb, yb, xqb, yqb = w @ x, w @ y, w @ xq, w @ yq
    num = w @ (y * xq - x * yq) - (yb * xqb - xb * yqb)
    den = w @ (x * xq + y * yq) - (xb * xqb + yb * yqb)
    theta = np.arctan2(num, den)
    c, s = np.cos(theta), np.sin(theta)
    tx = xb - (c * xqb - s * yqb)
    ty = yb - (s * xqb + c * yqb)
    rq = np.stack([c * xq - s * yq + tx, s * xq + c * yq + ty, q[:, 2]], axis=1)
    cost = float(w @ np.sum((p - rq) ** 2, axis=1))
    return float(theta), (float(tx), float(ty)), cost


def cloud_distance_plain(ca, cb, w):
    """(n, K, 3) against (m, K, 3) clouds: sqrt of the minimal weighted squared distance, pair by
    pair through :func:`optimal_alignment` (reference; slow)."""
    out = np.empty((len(ca), len(cb)))
    for i in range(len(ca)):
        for j in range(len(cb)):
            out[i, j] = np.sqrt(max(optimal_alignment(ca[i], cb[j], w)[2], 0.0))
    return out


def cloud_pair_distance(ca, cb, w):
    """Point cloud distance of matching pairs: ca[t] against cb[t] for (T, K, 3) clouds, float64
    (T,), by the same closed form as :func:`optimal_alignment` (used for a query's own speed)."""
    w = normalise_weights(w)
    a = np.asarray(ca, np.float64).copy()
    b = np.asarray(cb, np.float64).copy()
    a[:, :, :2] -= np.einsum("k,tkd->td", w, a[:, :, :2])[:, None, :]
    b[:, :, :2] -= np.einsum("k,tkd->td", w, b[:, :, :2])[:, None, :]
    dot = np.einsum("k,tk,tk->t", w, a[:, :, 0], b[:, :, 0]) + np.einsum("k,tk,tk->t", w, a[:, :, 1], b[:, :, 1])
    cross = np.einsum("k,tk,tk->t", w, a[:, :, 0], b[:, :, 1]) - np.einsum("k,tk,tk->t", w, a[:, :, 1], b[:, :, 0])
    d = (np.einsum("k,tkd->t", w, a ** 2) + np.einsum("k,tkd->t", w, b ** 2)
         - 2 * np.einsum("k,tk,tk->t", w, a[:, :, 2], b[:, :, 2]) - 2 * np.hypot(dot, cross))
    return np.sqrt(np.maximum(d, 0.0))


def cloud_operands(clouds, w, z0=0.0):
    """Per-frame operands of the fast point cloud distance, float32.

    Each cloud is first moved so that its weighted ground-plane centroid is at the origin (the
    optimal shift then vanishes and float32 keeps its precision far from the origin). Returns
    ``hor`` (F, 2K): sqrt(w) x, sqrt(w) y; ``ver`` (F, K + 2): sqrt(w) z, 1, and the spread
    P = sum w |p|^2 of the centred cloud. ``z0`` is subtracted from every height: the distance
    does not change, but sums near the pelvis height stay small in float32."""
    c = np.array(clouds, dtype=np.float64)
    c[:, :, 2] -= z0
    w = normalise_weights(w)
    sw = np.sqrt(w)
    c[:, :, :2] -= np.einsum("k,fkd->fd", w, c[:, :, :2])[:, None, :]
    spread = np.einsum("k,fkd->f", w, c ** 2)
    hor = np.concatenate([c[:, :, 0] * sw, c[:, :, 1] * sw], axis=1)
    ver = np.concatenate([c[:, :, 2] * sw, np.ones((len(c), 1)), spread[:, None]], axis=1)
    return hor.astype(np.float32), ver.astype(np.float32)


def cloud_query_operands(hor, ver):
    """The query side of the products: ``left_h`` (2n, 2K) gives 2a and 2b against the
    library's ``hor`` (a = sum w (x x' + y y'), b = sum w (x y' - y x') of centred clouds);
    ``left_v`` (n, K + 2) gives P + P' - 2 sum w z z' against its ``ver``."""
    k = hor.shape[1] // 2
    x, y = hor[:, :k], hor[:, k:]
    left_h = 2.0 * np.concatenate([np.concatenate([x, y], axis=1), np.concatenate([-y, x], axis=1)], axis=0)
    z, spread = ver[:, :k], ver[:, k + 1]
    left_v = np.concatenate([-2.0 * z, spread[:, None], np.ones((len(ver), 1), np.float32)], axis=1)
    return left_h.astype(np.float32), left_v.astype(np.float32)


def cloud_distance_from_operands(left_h, left_v, hor, ver, out=None, work=None):
    """sqrt(max(0, P + P' - 2 sum w z z' - 2 sqrt(a^2 + b^2))) for the query operands against
    library rows ``hor``, ``ver``: (n, m) float32 (``out`` and ``work`` may be reused buffers)."""
    n = len(left_v)
    ab = np.matmul(left_h, hor.T, out=work)                  # (2n, m): 2a then 2b
    out = np.matmul(left_v, ver.T, out=out)                  # (n, m)
    a, b = ab[:n], ab[n:]
    np.multiply(a, a, out=a)
    np.multiply(b, b, out=b)
    np.add(a, b, out=a)
    np.sqrt(a, out=a)                                        # 2 sqrt(a^2 + b^2)
    np.subtract(out, a, out=out)
    np.maximum(out, 0.0, out=out)
    return np.sqrt(out, out=out)


def cloud_distance(ca, cb, w):
    """Fast :func:`cloud_distance_plain` for clouds (n, K, 3) and (m, K, 3)."""
    ha, va = cloud_operands(ca, w)
    hb, vb = cloud_operands(cb, w)
    lh, lv = cloud_query_operands(ha, va)
    return cloud_distance_from_operands(lh, lv, hb, vb)
