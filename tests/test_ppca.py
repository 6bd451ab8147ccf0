"""PPCA segmentation (thesis 2.1.4): H against the textbook Mahalanobis distance, real-data boundaries."""

import warnings

import numpy as np
import pytest

from motion_index.indexers import Query, technique
from motion_index.indexers.entries import Entry
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.motion_data import motion_data
from motion_index.indexers.segmentation.ppca import mahalanobis_curve, ppca_boundaries, valley_peak
from motion_index.indexers.segmentation.common import (live_columns, ppca_mahalanobis, quaternion_frames,
                                                       segment_models, summarise)
from motion_index.io_amc.clip import load_clip


def ppca_gaussian(frames, r):
    """Textbook PPCA: mean and C = (W W^T + sigma^2 I) / (n - 1), W = V_r (S_r^2 - sigma^2 I)^(1/2)."""
    n, d = frames.shape
    mean = frames.mean(axis=0)
    _, s, vt = np.linalg.svd(frames - mean, full_matrices=True)
    s2 = np.zeros(d)
    s2[:len(s)] = s ** 2
    sigma2 = s2[r:].sum() / (d - r)
    w = vt[:r].T * np.sqrt(s2[:r] - sigma2)
    return mean, (w @ w.T + sigma2 * np.eye(d)) / (n - 1)


def textbook_h(frames, mean, cov):
    z = frames - mean
    return float(np.mean(np.einsum("td,de,te->t", z, np.linalg.inv(cov), z)))


def rank_at(frames, tau):
    s = np.linalg.svd(frames - frames.mean(axis=0), compute_uv=False) ** 2
    return int(np.argmax(np.cumsum(s) / s.sum() > tau) + 1)


def structured(rng, n, d, rank):
    basis = np.linalg.qr(rng.normal(size=(d, rank)))[0]
    t = np.linspace(0, 8, n)[:, None]
    return 1.0 + np.sin(t * rng.uniform(0.5, 2, rank)) @ basis.T + 0.05 * rng.normal(size=(n, d))


@pytest.mark.parametrize("d", [6, 40])  # more frames than dims, and fewer (sigma^2 keeps C invertible)
def test_h_equals_textbook_mahalanobis(d):
    rng = np.random.default_rng(5)
    y = structured(rng, 100, d, 3)
    k, T, delta, tau = 20, 15, 4, 0.95
    sizes, h = mahalanobis_curve(y, k, T, delta, tau)
    r = rank_at(y[:k], tau)
    want = [textbook_h(y[n:n + T], *ppca_gaussian(y[:n], r)) for n in sizes]
    assert list(sizes) == list(range(k, 100 - T + 1, delta))
    np.testing.assert_allclose(h, want, rtol=1e-8)


def test_h_unchanged_when_frozen_dims_are_dropped():
    """Constant (all-zero after the shift) columns add only zero eigenvalues; sigma^2 keeps D - r."""
    rng = np.random.default_rng(9)
    y = np.zeros((100, 12))
    y[:, [0, 3, 4, 7, 8, 11]] = structured(rng, 100, 6, 3)
    y -= y[0]
    k, T, delta, tau = 20, 15, 4, 0.95
    live, full = live_columns(y)
    assert live.shape[1] == 6 and full == 12
    sizes, h = mahalanobis_curve(live, k, T, delta, tau, full)
    r = rank_at(y[:k], tau)
    want = [textbook_h(y[n:n + T], *ppca_gaussian(y[:n], r)) for n in sizes]
    np.testing.assert_allclose(h, want, rtol=1e-8)


def test_segment_mahalanobis_equals_textbook():
    rng = np.random.default_rng(6)
    p, q = structured(rng, 80, 8, 2), structured(rng, 50, 8, 3)
    a, b = segment_models(summarise(np.concatenate([p, q]), [0, 80, 130], 8), None, 0.95)
    assert ppca_mahalanobis(a, b) == pytest.approx(textbook_h(q, *ppca_gaussian(p, a.r)), rel=1e-5)
    assert ppca_mahalanobis(b, a) == pytest.approx(textbook_h(p, *ppca_gaussian(q, b.r)), rel=1e-5)
    assert ppca_mahalanobis(a, a) == pytest.approx(textbook_h(p, *ppca_gaussian(p, a.r)), rel=1e-5)


def test_valley_then_peak():
    h = np.array([9.0, 6, 4, 3, 3.2, 3.1, 5, 8, 7.5, 4, 3, 3.5])
    assert valley_peak(h) == 7                         # valley 3 at 3, peak 8 at 7
    assert valley_peak(np.array([9.0, 7, 5, 4, 3.5, 3.6, 3.4, 3.3])) is None  # wiggle below R
    assert valley_peak(np.full(8, 2.0)) is None


def test_boundary_at_walk_salsa_join(walk_then_salsa):
    data, join = walk_then_salsa
    bounds = technique("ppca").features(data)["boundaries"]
    assert bounds[0] == 0 and bounds[-1] == data.frame_count
    assert np.min(np.abs(bounds[1:-1] - join)) <= 30, (bounds, join)  # within one second


def test_no_boundary_in_a_short_steady_signal():
    rng = np.random.default_rng(7)
    assert ppca_boundaries(structured(rng, 60, 8, 2), 38, 38, 3, 0.95) == [0, 60]


def test_search_ranks_all_and_localises(amc_path):
    t = technique("ppca")
    names = ["35_01", "35_02", "60_01", "05_04"]
    datas = [motion_data(load_clip(amc_path(n)), 30) for n in names]
    entries = [Entry(n, "", t.features(d), d.frame_map, d.frame_count) for n, d in zip(names, datas)]
    q = motion_data(load_clip(amc_path("60_01")), 30, 601, 1200)
    res = t.search(Query(q, "60_01", 601, 1200, "dance_salsa"), entries, top=None)
    assert len(res) == 4 and res[0].clip == "60_01"
    assert res[0].start <= 1200 and res[0].end >= 601  # the best segment overlaps the query
    assert all(res[i].score <= res[i + 1].score for i in range(3))
    arms = t.search(Query(q), entries, top=None, joints="arms")
    assert arms[0].clip == "60_01"


def test_vectorised_search_equals_plain_loop(amc_path):
    t = technique("ppca")
    names = ["35_01", "60_01", "05_04", "01_02"]
    datas = [motion_data(load_clip(amc_path(n)), 30) for n in names]
    entries = [Entry(n, "", t.features(d), d.frame_map, d.frame_count) for n, d in zip(names, datas)]
    entries.append(entries[0])
    for data, start, end in ((datas[1], 601, 1200), (datas[0], 1, 240), (datas[3], 1, 300)):
        q = Query(data.segment(start, end))
        for joints in (None, "arms"):
            for top in (None, 3):
                fast, plain = t.search(q, entries, top=top, joints=joints), t._search_plain(q, entries, top, joints)
                assert [m.clip for m in fast] == [m.clip for m in plain]
                assert [(m.start, m.end, m.match) for m in fast] == [(m.start, m.end, m.match) for m in plain]
                np.testing.assert_allclose([m.score for m in fast], [m.score for m in plain], rtol=1e-9)


def _one_frame_entry(t, data, clip):
    """A clip of one frame as a stored entry (features() now refuses such a clip; old caches or
    callers building entries themselves may still hold one)."""
    x, idx = quaternion_frames(data.local[:1])
    feats = summarise(x, [0, 1], t.components)
    feats["joint_names"] = np.array([data.joint_names[j] for j in idx])
    return Entry(clip, "", feats, data.frame_map[:1], 1)


def test_a_one_frame_segment_scores_inf_without_numpy_warnings(amc_path):
    """Before: "overflow encountered in divide" and "invalid value encountered in multiply"."""
    t = technique("ppca")
    names = ["35_01", "35_02"]
    datas = [motion_data(load_clip(amc_path(n)), 30) for n in names]
    entries = [Entry(n, "", t.features(d), d.frame_map, d.frame_count) for n, d in zip(names, datas)]
    q = Query(datas[0].segment(1, 240))
    want = {m.clip: m.score for m in t.search(q, entries, top=None)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = t.search(q, entries + [_one_frame_entry(t, datas[0], "one")], top=None)
    assert [m.clip for m in got] == names + ["one"] and got[-1].score == np.inf
    assert {m.clip: m.score for m in got[:2]} == pytest.approx(want, rel=1e-12)   # the others' do not change


def test_a_one_frame_clip_is_skipped_by_the_segment_techniques_with_the_reason(cmu, tmp_path):
    """Before, pca_svd and ppca left it out of every ranking without a word; features ranks it."""
    lib = tmp_path / "lib" / "35"
    lib.mkdir(parents=True)
    for f in ("35.asf", "35_01.amc", "35_02.amc"):
        (lib / f).symlink_to(cmu / "asfamc" / "35" / f)
    text = (cmu / "asfamc" / "35" / "35_01.amc").read_text().splitlines()
    (lib / "35_99.amc").write_text("\n".join(text[:text.index("2")]) + "\n")   # header and frame 1
    index = LibraryIndex(lib.parent, cache=tmp_path / "cache")
    techs = [technique("ppca"), technique("pca_svd"), technique("features")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = index.update(techs, workers=1)
        assert report.clips == 3 and sorted(report.computed) == ["35_01", "35_02", "35_99"]
        (skip,) = report.skipped
        assert str(skip) == f"{lib / '35_99.amc'}: " + "; ".join(
            f"{n}: the clip 35_99 has 1 frame(s) at 30 frames/s; a segment model needs at least 2" for n in ("ppca", "pca_svd"))
        for t in techs[:2]:
            assert sorted(m.clip for m in index.search("35_01", t, top=None)) == ["35_01", "35_02"]
        assert sorted(m.clip for m in index.search("35_01", techs[2], top=None)) == ["35_01", "35_02", "35_99"]
