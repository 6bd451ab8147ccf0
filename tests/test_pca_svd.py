"""PCA-SVD segmentation (thesis 2.1.3) and the preserved-information test (2.1.5) against full SVDs."""

import io

import numpy as np
import pytest

from motion_index.indexers import Query, technique
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import motion_data
from motion_index.indexers.segmentation.pca_svd import (first_boundary, information_match, pca_svd_boundaries,
                                           projection_errors)
from motion_index.indexers.segmentation.common import (combined_information, live_columns, quaternion_frames,
                                            scale_frames, segment_models, summarise)
from motion_index.io_amc.clip import load_clip


def svd_error(frames, r):
    """Textbook: centre, SVD, rebuild every frame from the first r right singular vectors."""
    mean = frames.mean(axis=0)
    q = frames - mean
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    v = vt[:r].T
    rebuilt = mean + (q @ v) @ v.T
    return float(np.sum((frames - rebuilt) ** 2))


def lowrank_walk(rng, n, d, rank, offset=1.0):
    basis = np.linalg.qr(rng.normal(size=(d, rank)))[0]
    t = np.linspace(0, 6, n)[:, None]
    coeff = np.sin(t * rng.uniform(0.5, 2, rank)) * rng.uniform(0.2, 1, rank)
    return offset + coeff @ basis.T + 0.01 * rng.normal(size=(n, d))


def test_incremental_errors_equal_full_svd():
    rng = np.random.default_rng(1)
    x = lowrank_walk(rng, 90, 12, 3, offset=np.r_[1.0, np.zeros(11)])  # a large mean, like quaternion w
    for r in (1, 2, 4):
        got = projection_errors(x - x[0], r, 20, 90)
        want = np.array([svd_error(x[:i], r) for i in range(20, 91)])
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)


def test_incremental_errors_equal_full_svd_with_fewer_frames_than_dims():
    rng = np.random.default_rng(8)
    x = lowrank_walk(rng, 150, 100, 4, offset=np.r_[1.0, np.zeros(99)])
    for r in (2, 5):  # a block of windows of 10..73 frames (Gram path), then 74..150 (scatter path)
        got = projection_errors(x - x[0], r, 10, 150)
        want = np.array([svd_error(x[:i], r) for i in range(10, 151)])
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)


def naive_first_boundary(y, k, tau, l, i0, k_sigma, warmup):
    """The thesis's loop written plainly: one full SVD per frame count i."""
    s = np.linalg.svd(y[:k] - y[:k].mean(axis=0), compute_uv=False) ** 2
    r = int(np.argmax(np.cumsum(s) / s.sum() > tau) + 1)
    e = {i: svd_error(y[:i], r) for i in range(k, len(y) + 1)}
    ds = []
    for i in range(max(i0, k + l), len(y) + 1):
        d = e[i] - e[i - l]
        if len(ds) >= max(2, warmup) and d > np.mean(ds) + k_sigma * np.std(ds):
            return i
        ds.append(d)
    return None


def test_fast_segmentation_equals_naive_svd_loop(walk_then_salsa):
    data, _ = walk_then_salsa
    x, _ = quaternion_frames(data.local)
    k, l, i0 = scale_frames(240, 30), scale_frames(60, 30), scale_frames(300, 30)
    y = x - x[0]
    for warmup in (0, l):  # the thesis (test from the second derivative on) and our default
        want = naive_first_boundary(y, k, 0.9, l, i0, 3.0, warmup)
        assert want is not None
        assert first_boundary(y, k, 0.9, l, i0, 3.0, warmup) == want
        live, full = live_columns(y)  # as pca_svd_boundaries runs it: the frozen dofs' columns dropped
        assert live.shape[1] < full == y.shape[1]
        assert first_boundary(live, k, 0.9, l, i0, 3.0, warmup, full) == want


def test_boundary_at_walk_salsa_join(walk_then_salsa):
    data, join = walk_then_salsa
    bounds = technique("pca_svd").features(data)["boundaries"]
    assert bounds[0] == 0 and bounds[-1] == data.frame_count
    assert np.min(np.abs(bounds[1:-1] - join)) <= 30, (bounds, join)  # within one second


def test_parameters_scale_with_rate():
    assert [scale_frames(p, 30) for p in (240, 60, 300, 150, 10)] == [60, 15, 75, 38, 3]
    assert [scale_frames(p, 120) for p in (240, 60, 300)] == [240, 60, 300]


def segments_of(*parts, components=48, tau=0.9):
    x = np.concatenate(parts)
    bounds = np.cumsum([0] + [len(p) for p in parts])
    return segment_models(summarise(x, bounds, components), None, tau)


def test_combined_information_equals_svd_of_joined_frames():
    rng = np.random.default_rng(2)
    p, q = lowrank_walk(rng, 50, 10, 2), lowrank_walk(rng, 70, 10, 3, offset=0.5)
    a, b = segments_of(p, q)
    for first, second, seg in ((p, q, a), (q, p, b)):
        s = np.linalg.svd(np.concatenate([first, second]) - np.concatenate([first, second]).mean(0),
                          compute_uv=False) ** 2
        want = np.sum(s[:seg.r]) / np.sum(s)
        got = combined_information(a, b)[0 if seg is a else 1]
        assert got == pytest.approx(want, rel=1e-6)  # summaries are stored as float32


def test_preserved_information_test_on_constructed_segments():
    rng = np.random.default_rng(3)
    d = 12
    plane = np.linalg.qr(rng.normal(size=(d, 2)))[0]
    other = np.linalg.qr(rng.normal(size=(d, 2)))[0]
    other -= plane @ (plane.T @ other)  # orthogonal to the first plane
    other = np.linalg.qr(other)[0]

    def sample(basis, n):
        return rng.normal(size=(n, 2)) * [1.0, 0.6] @ basis.T + 1e-3 * rng.normal(size=(n, d))

    a, b = segments_of(sample(plane, 80), sample(plane, 60))
    e1, e2 = combined_information(a, b)
    assert a.r == b.r == 2 and min(e1, e2) > 0.9
    assert information_match(a, b, 0.9, 0.02)          # same subspace: equal and preserved

    a, c = segments_of(sample(plane, 80), sample(other, 60))
    assert not information_match(a, c, 0.9, 0.02)      # different subspaces: information lost
    assert max(combined_information(a, c)) < 0.9

    line = np.outer(rng.normal(size=80), plane[:, 0]) + 1e-3 * rng.normal(size=(80, d))
    volume = rng.normal(size=(60, 4)) @ np.linalg.qr(rng.normal(size=(d, 4)))[0].T
    a, c = segments_of(line, volume)
    e1, e2 = combined_information(a, c)
    assert a.r == 1 and c.r >= 3 and abs(e1 - e2) > 0.02  # "equal" fails: E_r1 and E_r2 differ
    assert not information_match(a, c, 0.9, 0.02)


def test_subspace_distance_zero_for_same_segment_and_larger_for_other():
    rng = np.random.default_rng(4)
    t = technique("pca_svd")
    p = lowrank_walk(rng, 120, 10, 2)
    a, b = segments_of(p[:60], p[60:])
    c, = segments_of(lowrank_walk(rng, 60, 10, 2, offset=0.0))
    assert t.pair_distance(a, a) == pytest.approx(0.0, abs=1e-9)
    assert t.pair_distance(a, b) < t.pair_distance(a, c)


@pytest.fixture(scope="module")
def library(amc_path):
    t = technique("pca_svd")
    names = ["35_01", "35_02", "60_01", "01_02"]
    return t, [Entry(n, str(amc_path(n)), t.features(motion_data(load_clip(amc_path(n)), 30)),
                     motion_data(load_clip(amc_path(n)), 30).frame_map, 0) for n in names]


def test_features_are_plain_arrays(library):
    t, entries = library
    for key, value in entries[0].features.items():
        assert isinstance(value, np.ndarray), key
        buf = io.BytesIO()
        np.save(buf, value, allow_pickle=False)
        buf.seek(0)
        np.testing.assert_array_equal(np.load(buf, allow_pickle=False), value)


def test_search_ranks_walk_first_and_localises(library, amc_path):
    t, entries = library
    q = motion_data(load_clip(amc_path("35_01")), 30, 1, 240)
    for joints in (None, "legs"):
        res = t.search(Query(q, "35_01", 1, 240, "walk"), entries, top=None, joints=joints)
        assert len(res) == len(entries)
        assert [m.clip for m in res[:2]] == ["35_01", "35_02"]
        assert all(res[i].score <= res[i + 1].score for i in range(len(res) - 1))
        own = res[0]
        assert 1 <= own.start <= 240 and own.end > own.start
        if joints is None:  # the global threshold separates walk from salsa and climb here
            assert [m.match for m in res] == [True, True, False, False]
    assert len(t.search(Query(q), entries, top=2)) == 2
    with pytest.raises(ValueError, match="at least 8"):
        t.search(Query(q.segment(1, 12)), entries)  # 3 rows at 30 frames/s


def test_unknown_parameter_and_similarity_rejected():
    with pytest.raises(ValueError, match="unknown parameter"):
        technique("pca_svd", kk=3)
    with pytest.raises(ValueError, match="similarity"):
        technique("pca_svd", similarity="cosine")
    assert pca_svd_boundaries(np.zeros((10, 8)), 60, 0.9, 15, 75, 3.0) == [0, 10]


def assert_same_results(fast, plain):
    assert [m.clip for m in fast] == [m.clip for m in plain]
    assert [(m.start, m.end, m.match) for m in fast] == [(m.start, m.end, m.match) for m in plain]
    np.testing.assert_allclose([m.score for m in fast], [m.score for m in plain], rtol=1e-9, atol=1e-12)


def test_vectorised_search_equals_plain_loop(library, amc_path):
    """The stacked search gives the plain per-pair loop's scores, order and localisation."""
    t, entries = library
    entries = entries + [entries[1]]  # a duplicate clip: equal scores keep the entries' order
    for clip, start, end in (("35_01", 1, 240), ("60_01", 301, 900), ("01_02", 1, 400)):
        q = Query(motion_data(load_clip(amc_path(clip)), 30, start, end))
        for joints in (None, "legs", "arms"):
            for top in (None, 2):
                assert_same_results(t.search(q, entries, top=top, joints=joints),
                                    t._search_plain(q, entries, top, joints))
    prepared = t.prepare(entries)
    assert t.prepared(prepared) is prepared  # fits: reused as it is
    legs = t.prepared(prepared, "legs")  # another body part: prepared again
    assert legs is not prepared and legs.state.dim == 4 * 10 and t.prepared(legs, "legs") is legs  # 10 leg bones
    assert technique(t.name, tau=t.params["tau"] / 2).prepared(prepared) is not prepared  # other parameters
