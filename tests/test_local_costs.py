"""Local costs against independent references: a dense search over rotation angles with a
least-squares shift, rotation matrices for the quaternion angle, and pair-by-pair loops."""

import numpy as np
import pytest

from motion_index.indexers.dtw import local_costs as lc
from motion_index.indexers.dtw.dtw_3d import cloud_distance_f64
from motion_index.indexers.dtw.dtw_quat import relative_rotations, without_heading, mirror_world
from motion_index.io_amc.rotations import quat_to_matrix, matrix_to_quat


def rot_z(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def dense_search(p, q, w, angles=3600):
    """min over 3600 angles of the weighted squared distance after the least-squares shift."""
    w = w / w.sum()
    best = (np.inf, None)
    for a in np.linspace(0, 2 * np.pi, angles, endpoint=False):
        r = q @ rot_z(a).T
        # least squares ground-plane shift: solve the normal equations of sum w ||p - r - t||^2
        t, *_ = np.linalg.lstsq(np.vstack([np.sqrt(w[k]) * np.eye(3)[:, :2] for k in range(len(w))]),
                                np.concatenate([np.sqrt(w[k]) * (p[k] - r[k]) for k in range(len(w))]), rcond=None)
        r = r + np.array([t[0], t[1], 0.0])
        cost = float(w @ np.sum((p - r) ** 2, axis=1))
        if cost < best[0]:
            best = (cost, a)
    return best


def test_closed_form_alignment_against_dense_search():
    rng = np.random.default_rng(0)
    for trial in range(3):
        p = rng.normal(size=(12, 3))
        theta = rng.uniform(0, 2 * np.pi)
        q = (p - [0.3, -1.0, 0]) @ rot_z(-theta).T + rng.normal(scale=0.3, size=(12, 3))
        w = rng.random(12)
        a, (tx, ty), cost = lc.optimal_alignment(p, q, w)
        dense, angle = dense_search(p, q, w)
        assert cost <= dense + 1e-12                    # the closed form is the true minimum
        assert cost == pytest.approx(dense, abs=1e-4)   # and the grid gets close to it
        assert np.angle(np.exp(1j * (a - angle))) == pytest.approx(0, abs=2 * np.pi / 3600)


def test_alignment_recovers_a_rigid_motion():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(20, 3))
    q = (p - [1.0, 2.0, 0.0]) @ rot_z(0.7)               # p = R(0.7) q + t exactly
    a, (tx, ty), cost = lc.optimal_alignment(p, q, np.ones(20))
    assert a == pytest.approx(0.7)
    assert (tx, ty) == pytest.approx((1.0, 2.0))
    assert cost == pytest.approx(0.0, abs=1e-20)


def test_fast_cloud_distance_equals_pairwise_closed_form():
    rng = np.random.default_rng(2)
    ca, cb, w = rng.normal(size=(7, 15, 3)), rng.normal(size=(9, 15, 3)), rng.random(15)
    ref = lc.cloud_distance_plain(ca, cb, w)
    assert np.allclose(lc.cloud_distance(ca, cb, w), ref, atol=1e-5)
    assert np.allclose(cloud_distance_f64(ca, cb, w), ref, atol=1e-12)
    # invariance: turning and shifting one side does not change the distance
    moved = cb @ rot_z(2.0).T + [5.0, -3.0, 0.0]
    assert np.allclose(cloud_distance_f64(ca, moved, w), ref, atol=1e-10)


def test_cloud_pair_distance_equals_pairwise_alignment():
    """Matching pairs ca[t], cb[t] against the per-pair closed-form alignment."""
    rng = np.random.default_rng(12)
    ca, cb, w = rng.normal(size=(11, 9, 3)), rng.normal(size=(11, 9, 3)), rng.random(9)
    ref = np.array([np.sqrt(max(lc.optimal_alignment(ca[t], cb[t], w)[2], 0.0)) for t in range(11)])
    assert np.allclose(lc.cloud_pair_distance(ca, cb, w), ref, atol=1e-10)
    assert np.allclose(lc.cloud_pair_distance(ca, ca, w), 0.0, atol=1e-6)


def test_window_clouds_and_weights():
    p = np.arange(4 * 2 * 3, dtype=float).reshape(4, 2, 3)
    c = lc.window_clouds(p, 1)
    assert c.shape == (4, 6, 3)
    assert np.array_equal(c[0], np.concatenate([p[0], p[0], p[1]]))
    assert np.array_equal(c[3], np.concatenate([p[2], p[3], p[3]]))
    assert lc.cloud_weights([1, 3], 2).sum() == pytest.approx(1.0)
    s = lc.window_clouds(np.arange(10.0).reshape(10, 1, 1) * np.ones((1, 1, 3)), 2, step=3)
    assert s.shape == (10, 5, 3)
    assert list(s[4, :, 0]) == [0, 1, 4, 7, 9] and list(s[0, :, 0]) == [0, 0, 0, 3, 6]


def random_quats(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_geodesic_against_rotation_matrices():
    rng = np.random.default_rng(3)
    qa, qb, w = random_quats(rng, (5, 4)), random_quats(rng, (6, 4)), rng.random(4)
    ref = np.zeros((5, 6))
    wn = w / w.sum()
    for i in range(5):
        for j in range(6):
            for b in range(4):
                Ra, Rb = quat_to_matrix(qa[i, b]), quat_to_matrix(qb[j, b])
                phi = np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))   # angle of q1^-1 q2
                ref[i, j] += wn[b] * (2 / np.pi) * (phi / 2)                    # quaternion angle = phi/2
    assert np.allclose(lc.geodesic_plain(qa, qb, w), ref, atol=1e-7)
    assert np.allclose(lc.geodesic(qa, qb, w), ref, atol=1e-5)
    # sign of a quaternion does not matter
    assert np.allclose(lc.geodesic_plain(-qa, qb, w), ref, atol=1e-7)


def test_chordal_is_frobenius_distance_of_matrices():
    rng = np.random.default_rng(4)
    qa, qb, w = random_quats(rng, (5, 3)), random_quats(rng, (4, 3)), rng.random(3)
    wn = w / w.sum()
    ref = np.zeros((5, 4))
    for i in range(5):
        for j in range(4):
            for b in range(3):
                diff = quat_to_matrix(qa[i, b]) - quat_to_matrix(qb[j, b])
                ref[i, j] += wn[b] * np.sum(diff ** 2) / 8
    assert np.allclose(lc.chordal_plain(qa, qb, w), ref, atol=1e-10)
    assert np.allclose(lc.chordal(qa, qb, w), ref, atol=1e-6)
    assert np.allclose(lc.chordal(-qa, qb, w), ref, atol=1e-6)


def test_quaternion_representation_invariances():
    rng = np.random.default_rng(5)
    names = ["root", "lowerback", "lfemur", "rfemur", "lhipjoint", "rhipjoint"]
    parents = [-1, 0, 4, 5, 0, 0]  # the ASF hierarchy of these joints
    world = random_quats(rng, (8, len(names)))
    turn = matrix_to_quat(rot_z(1.3))
    turned = np.stack([[_mul(turn, world[f, j]) for j in range(len(names))] for f in range(8)])
    a, b = relative_rotations(world, parents), relative_rotations(turned, parents)
    assert np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0)        # heading does not matter
    for f in range(3):  # a child's rotation relative to its parent, as matrices: W_p^T W_b
        want = quat_to_matrix(world[f, 4]).T @ quat_to_matrix(world[f, 2])
        assert np.allclose(quat_to_matrix(a[f, 2]), want)
    tilt = without_heading(world[:, 0])
    assert np.allclose(tilt[:, 3], 0.0, atol=1e-12)                  # no turn about z is left
    # mirror: reflecting the world rotation matrices in x maps to the swapped, reflected quats
    S = np.diag([-1.0, 1.0, 1.0])
    m = mirror_world(world, names)
    for f in range(3):
        for j, src in [(2, 3), (3, 2), (0, 0)]:
            want = S @ quat_to_matrix(world[f, src]) @ S
            assert np.allclose(quat_to_matrix(m[f, j]), want)


def _mul(a, b):
    from motion_index.io_amc.rotations import quat_multiply
    return quat_multiply(a, b)
