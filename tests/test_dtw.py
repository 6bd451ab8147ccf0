"""DTW against the textbook O(nm) recurrence, the fast row method and block search against the
plain per-clip computation, and subsequence search finding planted queries in real clips."""

import numpy as np
import pytest

from motion_index.indexers import dtw as D
from motion_index.indexers import technique, Query
from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc.errors import ParameterError
from motion_index.io_amc.clip import load_clip

INF = float("inf")


def textbook(C, subsequence=False, allowed=None):
    """Pure Python double loop: accumulated costs as nested lists."""
    n, m = len(C), len(C[0])
    ok = allowed or (lambda i, j: True)
    acc = [[INF] * m for _ in range(n)]
    for i in range(n):
        for j in range(m):
            if not ok(i, j):
                continue
            c = float(C[i][j])
            if i == 0 and (subsequence or j == 0):
                acc[i][j] = c
                continue
            best = INF
            if i > 0 and j > 0:
                best = min(best, acc[i - 1][j - 1])
            if i > 0:
                best = min(best, acc[i - 1][j])
            if j > 0:
                best = min(best, acc[i][j - 1])
            acc[i][j] = c + best
    return acc


def textbook_path(acc, subsequence):
    n, m = len(acc), len(acc[0])
    i = n - 1
    j = min(range(m), key=lambda k: acc[i][k]) if subsequence else m - 1
    path = [(i, j)]
    while i > 0 or (j > 0 and not subsequence):
        cands = []
        if i > 0 and j > 0:
            cands.append((acc[i - 1][j - 1], 0, (i - 1, j - 1)))
        if i > 0:
            cands.append((acc[i - 1][j], 1, (i - 1, j)))
        if j > 0:
            cands.append((acc[i][j - 1], 2, (i, j - 1)))
        i, j = min(cands)[2]
        path.append((i, j))
    return path[::-1]


def brute_banded_subsequence(C, r):
    """Best banded subsequence cost by trying every start column s separately."""
    n, m = C.shape
    best = INF
    for s in range(m):
        acc = textbook(C[:, s:], subsequence=False, allowed=lambda i, j: abs(j - i) <= r)
        best = min(best, min(acc[n - 1]))
    return best


@pytest.mark.parametrize("subsequence", [False, True])
def test_matches_textbook_recurrence(subsequence):
    rng = np.random.default_rng(1)
    for _ in range(20):
        n, m = rng.integers(1, 9), rng.integers(1, 14)
        if subsequence is False and n > m:
            n, m = m, n
        C = rng.random((n, m))
        ref = np.array(textbook(C.tolist(), subsequence))
        acc = D.accumulate(C, subsequence)
        assert np.allclose(acc, ref, rtol=1e-12, atol=1e-12)
        cost, path = D.dtw(C, subsequence)
        want = textbook_path(ref.tolist(), subsequence)
        assert path == want
        assert cost == pytest.approx(sum(C[i, j] for i, j in path), rel=1e-12)
        if not subsequence:
            assert path[0] == (0, 0) and path[-1] == (n - 1, m - 1)


def test_fast_rows_on_larger_inputs():
    rng = np.random.default_rng(2)
    C = rng.random((25, 300))
    for sub in (False, True):
        ref = np.array(textbook(C.tolist(), sub))
        assert np.allclose(D.accumulate(C, sub), ref, rtol=1e-10)


def test_whole_band_matches_masked_textbook():
    rng = np.random.default_rng(3)
    for n, m, r in [(6, 9, 2.0), (10, 10, 1.0), (7, 20, 4.0), (12, 15, 3.0)]:
        C = rng.random((n, m))
        slope = (m - 1) / (n - 1)
        ref = textbook(C.tolist(), False, lambda i, j: abs(j - i * slope) <= r + 1e-9)
        cost, path = D.dtw(C, subsequence=False, band=r)
        assert cost == pytest.approx(ref[n - 1][m - 1], rel=1e-12)
        assert all(abs(j - i * slope) <= r + 1e-9 for i, j in path)
        assert cost == pytest.approx(sum(C[i, j] for i, j in path), rel=1e-12)
        # a band can only raise the cost
        assert cost >= D.dtw(C)[0] - 1e-12


def test_subsequence_band_matches_brute_force_over_starts():
    rng = np.random.default_rng(4)
    for n, m, r in [(4, 9, 1), (6, 12, 2), (5, 15, 0), (7, 10, 3)]:
        C = rng.random((n, m))
        cost, path = D.dtw(C, subsequence=True, band=r)
        assert cost == pytest.approx(brute_banded_subsequence(C, r), rel=1e-12)
        s = path[0][1]
        assert path[0][0] == 0 and path[-1][0] == n - 1
        assert all(abs(j - s - i) <= r for i, j in path)
        assert cost == pytest.approx(sum(C[i, j] for i, j in path), rel=1e-12)
        # r large enough means no constraint at all
    C = rng.random((5, 12))
    assert D.dtw(C, True, band=20)[0] == pytest.approx(D.dtw(C, True)[0], rel=1e-12)


def test_block_search_matches_per_clip_dtw():
    rng = np.random.default_rng(5)
    n, dim = 12, 6
    q = rng.random((n, dim)).astype(np.float32)
    clips = [rng.random((int(k), dim)).astype(np.float32) for k in rng.integers(5, 200, size=40)]

    def local(a, b):
        return np.sqrt(np.maximum(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1), 0))

    blocks = D.Blocks([len(c) for c in clips], lambda k: (clips[k],), max_cells=600)
    assert sum(len(b[0]) for b in blocks.blocks) == len(clips)

    def cost(ops):
        return local(q, ops[0]).astype(np.float32)

    ref = [D.dtw(local(q.astype(np.float64), c.astype(np.float64)), True) for c in clips]
    every = D.subsequence_search(blocks, cost, n, top=None)
    for k, (c, path) in enumerate(ref):
        assert every[k][0] == pytest.approx(c, rel=1e-5)
        assert every[k][1] == path[-1][1]
    top = D.subsequence_search(blocks, cost, n, top=5)
    want = sorted(range(len(clips)), key=lambda k: ref[k][0])[:5]
    assert set(want) <= set(top)
    got = sorted(top, key=lambda k: top[k][0])[:5]
    assert got == want


def test_warp_counts_and_regression():
    path = [(0, 0), (1, 0), (1, 1), (2, 2), (2, 3)]
    assert D.warp_counts(path) == (1, 2, 5)
    rng = np.random.default_rng(6)
    A = np.column_stack([rng.random((30, 4)), np.ones(30)])
    truth = np.array([50.0, -3.0, 2.0, 1.0, 10.0])
    B = A @ truth
    rel = B < np.median(B)
    x = D.fit_warp_regression(A, rel)
    assert np.allclose(x, np.linalg.lstsq(A, np.where(rel, 0.0, 100.0), rcond=None)[0])


@pytest.fixture(scope="module")
def real_entries(amc_path):
    names = ["35_01", "16_15", "05_04", "09_06", "60_01", "131_07", "35_02", "60_02", "05_09", "17_10",
             "49_08", "131_03"]
    paths = [amc_path(n) for n in names]
    out = {}
    for tname in ("dtw_3d", "dtw_quat"):
        tech = technique(tname)
        out[tname] = (tech, entries_from_paths(tech, paths))
    return out, {n: load_clip(p) for n, p in zip(names, paths)}


@pytest.mark.parametrize("tname", ["dtw_3d", "dtw_quat"])
def test_planted_query_found_at_its_frames(real_entries, tname):
    (techs, clips) = real_entries
    _, entries = techs[tname]
    tech = technique(tname, two_way=0)                # the forward cost (two-way: test_two_way.py)
    clip = clips["60_01"]
    start, end = 1 + 4 * 150, 4 * 150 + 240          # rows of the 30 frames/s library align
    qd = motion_data(clip, 30, start, end)
    plain = tech.search(Query(qd), entries, top=3)[0]
    if tname == "dtw_3d":   # turned, moved and raised 0.4 m (floor="local"): the cost must not change
        a = 1.0
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        qd.positions = qd.positions @ R.T + np.array([3.0, -2.0, 0.4])
    best = tech.search(Query(qd), entries, top=3)[0]
    assert best.score == pytest.approx(plain.score, abs=1e-9)
    assert best.clip == "60_01"
    # only the query's first and last windows differ (they repeat the segment's end frames), and
    # for dtw_3d the ground under the actor in the query's first and last 0.5 s, which the query
    # estimates from its own frames (proportions.ground_heights): millimetres
    assert best.score == pytest.approx(0.0, abs=5e-3 if tname == "dtw_3d" else 1e-4)
    assert best.start == start
    assert abs(best.end - end) <= 3                 # the last row maps to a frame <= end


@pytest.mark.parametrize("tname,params", [("dtw_3d", {}), ("dtw_quat", {}), ("dtw_3d", {"mirror": False}),
                                          ("dtw_quat", {"distance": "geodesic"}),
                                          ("dtw_quat", {"weighting": "none"}), ("dtw_3d", {"weighting": "none"}),
                                          ("dtw_3d", {"window_step": 6})])
def test_fast_search_equals_plain_on_real_clips(real_entries, tname, params, amc_path):
    (techs, clips) = real_entries
    entries = techs[tname][1]
    tech = technique(tname, **params)
    qd = motion_data(clips["35_01"], 30, 41, 280)
    fast = tech.search(Query(qd), entries, top=10)
    plain = tech._search_plain(Query(qd), entries, 10, None)
    assert len(fast) == 10
    assert [m.clip for m in fast] == [m.clip for m in plain]
    for a, b in zip(fast, plain):
        assert a.score == pytest.approx(b.score, rel=1e-9)
        assert (a.start, a.end) == (b.start, b.end)
    # the fast path itself (float32 block search) agrees with the float64 plain costs
    names = tech._names(entries[0])
    idx, w = tech._joints(names, None)
    variants = tech.query_variants(qd, names, idx, w)
    cost, n, _ = variants[0]
    blocks = tech.prepare(entries).state
    slack = n * tech.cell_error(blocks, variants)
    res = D.subsequence_search(blocks, cost, n, top=None)
    for k, e in enumerate(entries):
        ref = D.dtw(tech.plain_cost(qd, e.features, idx, w, False), True)[0]
        assert abs(res[k][0] - ref) <= slack + 1e-4 * ref


def test_whole_mode_and_joint_subset(real_entries):
    (techs, clips) = real_entries
    entries = techs["dtw_quat"][1]
    tech = technique("dtw_quat", mode="whole")
    qd = motion_data(clips["35_01"], 30)
    ms = tech.search(Query(qd), entries, top=None)
    assert len(ms) == len(entries) and ms[0].clip == "35_01"
    assert (ms[0].start, ms[0].end) == (1, entries[0].frames)  # the whole file, to its last frame
    legs = technique("dtw_quat").search(Query(qd), entries, top=None, joints="legs")
    assert len(legs) == len(entries) and legs[0].clip == "35_01"
    assert legs[1].score != ms[1].score


def test_features_are_plain_arrays(real_entries):
    (techs, _) = real_entries
    for tech, entries in techs.values():
        for v in entries[0].features.values():
            assert isinstance(v, np.ndarray) and v.dtype != object


@pytest.mark.parametrize("tname,params", [("dtw_3d", {}), ("dtw_quat", {}), ("dtw_quat", {"distance": "geodesic"}),
                                          ("dtw_quat", {"distance": "chordal"})])
def test_clip_lower_bounds_never_exceed_the_cost(real_entries, tname, params):
    """The projection bounds used to skip clips are true lower bounds of the plain DTW cost."""
    (techs, clips) = real_entries
    entries = techs[tname][1]
    tech = technique(tname, **params)
    qd = motion_data(clips["05_04"], 30, 101, 340)
    blocks = tech.prepare(entries).state
    names = tech._names(entries[0])
    idx, w = tech._joints(names, None)
    cost, n, _ = tech.query_variants(qd, names, idx, w)[0]
    lb = D.clip_lower_bounds(blocks, D.bound_query(tech.bound_features(cost.ops, blocks.basis, blocks.weights)),
                             tech.bound_to_cost, n)
    slack = n * tech.cell_error(blocks, tech.query_variants(qd, names, idx, w))
    for b, (bidx, *_rest) in zip(lb, blocks.blocks):
        for k, bound in zip(bidx, b):
            ref = D.dtw(tech.plain_cost(qd, entries[k].features, idx, w, False), True)[0]
            assert bound - slack <= ref
            if params.get("distance") != "geodesic":   # (sin^2 under a linear angle: weak there)
                assert bound > 0.2 * ref or ref < 0.05 * n   # and they are not trivial


def loop_motion_weights(speed_of, n, k, h, floor):
    """Textbook version of the motion weights: one frame at a time."""
    speed = [speed_of(max(i - k, 0), min(i + k, n - 1)) for i in range(n)]
    smooth = []
    for i in range(n):
        window = speed[max(i - h, 0): min(i + h, n - 1) + 1]
        smooth.append(sum(window) / len(window))
    mean = sum(smooth) / n
    w = [s + floor * mean for s in smooth]
    return np.array(w) / (sum(w) / n)


def test_motion_weights_against_loop():
    rng = np.random.default_rng(8)
    poses = np.cumsum(rng.normal(size=(90, 3)) * (rng.random((90, 1)) < 0.3), axis=0)
    dist = lambda a, b: np.linalg.norm(poses[a] - poses[b], axis=-1)
    fps = 30.0
    k = round(D.WEIGHT_LAG * fps)
    h = round(D.WEIGHT_SMOOTH * fps)
    got = D.motion_weights(dist, len(poses), fps)
    want = loop_motion_weights(lambda a, b: float(dist(a, b)), len(poses), k, h, D.WEIGHT_FLOOR)
    assert np.allclose(got, want, rtol=1e-12)
    assert got.mean() == pytest.approx(1.0)
    # a still query gets equal weights; a still query with one movement weights the movement
    still = np.zeros((60, 3))
    assert np.allclose(D.motion_weights(lambda a, b: np.linalg.norm(still[a] - still[b], axis=-1), 60, fps), 1.0)
    burst = still.copy()
    burst[30:36] = np.arange(6)[:, None]
    burst[36:] = 5.0
    wb = D.motion_weights(lambda a, b: np.linalg.norm(burst[a] - burst[b], axis=-1), 60, fps)
    assert wb[32] > 5 * wb[5] and wb[32] > 5 * wb[55]


@pytest.mark.parametrize("tname,params", [("dtw_3d", {}), ("dtw_quat", {}), ("dtw_quat", {"distance": "geodesic"}),
                                          ("dtw_quat", {"distance": "chordal"})])
def test_frame_costs_equal_the_plain_local_costs(real_entries, tname, params):
    """The query's own pose distances (for its weights) are the plain local costs of the query
    against itself as a library clip."""
    (techs, clips) = real_entries
    entries = techs[tname][1]
    tech = technique(tname, **params)
    qd = motion_data(clips["131_07"], 30, 101, 400)
    names = tech._names(entries[0])
    idx, w = tech._joints(names, None)
    C = tech.plain_cost(qd, tech.features(qd), idx, w, False)
    rng = np.random.default_rng(9)
    a, b = rng.integers(0, qd.frame_count, size=(2, 50))
    assert np.allclose(tech.frame_costs(qd, idx, w, a, b), C[a, b], rtol=1e-5, atol=1e-6)


def test_weighted_search_is_row_weighted_dtw(real_entries):
    """weighting="motion" ranks by the subsequence DTW of the row-weighted plain costs, and its
    weighted projection bounds stay below that cost."""
    (techs, clips) = real_entries
    entries = techs["dtw_quat"][1]
    tech = technique("dtw_quat")
    qd = motion_data(clips["131_07"], 30, 1, 400)
    names = tech._names(entries[0])
    idx, w = tech._joints(names, None)
    rw = tech.row_weights(qd, idx, w)
    assert rw is not None and rw.mean() == pytest.approx(1.0) and rw.max() > 2 * rw.min()
    ref = {e.clip: D.dtw(tech.plain_cost(qd, e.features, idx, w, False) * rw[:, None], True)[0] / len(rw)
           for e in entries}
    got = tech.search(Query(qd), entries, top=None)
    assert [m.clip for m in got] == sorted(ref, key=ref.get)
    for m in got:
        assert m.score == pytest.approx(ref[m.clip], rel=1e-9)
    assert technique("dtw_quat", mode="whole").row_weights(qd, idx, w) is None
    blocks = tech.prepare(entries).state
    cost, n, _ = tech.query_variants(qd, names, idx, w)[0]
    lb = D.clip_lower_bounds(blocks, D.bound_query(tech.bound_features(cost.ops, blocks.basis, blocks.weights)),
                             tech.bound_to_cost, n, rw)
    slack = n * rw.max() * tech.cell_error(blocks, [(cost, n, False)])
    for b, (bidx, *_rest) in zip(lb, blocks.blocks):
        for k, bound in zip(bidx, b):
            assert bound - slack <= ref[entries[k].clip] * n


def test_geodesic_bound_constant():
    """GEODESIC_BOUND sin^2 theta <= 2 theta / pi on [0, pi/2], and the constant is the best one."""
    from motion_index.indexers.dtw.dtw_quat import GEODESIC_BOUND
    t = np.linspace(0.0, np.pi / 2, 200001)
    assert np.all(GEODESIC_BOUND * np.sin(t) ** 2 <= 2 * t / np.pi + 1e-15)
    assert np.any(1.001 * GEODESIC_BOUND * np.sin(t) ** 2 > 2 * t / np.pi)


def loop_most_active(positions, n):
    """By hand: every window's summed mean joint step, the first best."""
    best, at = -1.0, 0
    for a in range(len(positions) - n + 1):
        total = 0.0
        for t in range(a, a + n - 1):
            total += float(np.mean(np.linalg.norm(positions[t + 1] - positions[t], axis=1)))
        if total > best + 1e-12:
            best, at = total, a
    return at


def test_most_active_window_against_loop():
    from motion_index.indexers.dtw.technique import most_active_window
    rng = np.random.default_rng(4)
    for n in (1, 2, 7, 30):
        p = rng.standard_normal((40, 5, 3)).cumsum(axis=0) * rng.uniform(0, 2, (40, 1, 1))
        assert most_active_window(p, n) == loop_most_active(p, n)
    assert most_active_window(np.zeros((5, 2, 3)), 9) == 0


@pytest.mark.parametrize("tname", ["dtw_3d", "dtw_quat"])
def test_long_query_searched_by_its_active_part(real_entries, amc_path, tname):
    """max_query_seconds: standing (the first frame held for 6 s) + a walk + standing again is
    searched exactly as the walk window alone; 0 keeps the whole query (the thesis)."""
    import dataclasses
    walk = motion_data(load_clip(amc_path("35_01")), 30, 1, 120)  # 4 s
    n = len(walk.positions)
    hold = lambda a, k: np.repeat(a[:1], k, axis=0)
    parts = lambda a: np.concatenate([hold(a, 180), a, hold(a[-1:], 180)])
    rows = 180 + n + 180
    long = dataclasses.replace(walk, positions=parts(walk.positions), world=parts(walk.world),
                               local=parts(walk.local), frame_map=np.arange(1, rows + 1), name="stand+walk+stand")
    entries = real_entries[0][tname][1]
    t = technique(tname, max_query_seconds=n / 30.0, two_way=0)   # two-way: the reverse sees the whole query
    got = t.search(Query(long), entries, top=3)
    window = long.segment(181, 180 + n)
    want = technique(tname, two_way=0).search(Query(window), entries, top=3)
    assert [(m.clip, m.start, m.end) for m in got] == [(m.clip, m.start, m.end) for m in want]
    assert [m.score for m in got] == pytest.approx([m.score for m in want])
    whole = technique(tname, two_way=0).search(Query(long), entries, top=3)
    assert [m.score for m in whole] != pytest.approx([m.score for m in want])
    with pytest.raises(ValueError):
        technique(tname, max_query_seconds=-1)


def test_dtw_3d_floor_names():
    from motion_index.indexers.dtw.dtw_3d import FLOORS
    assert technique("dtw_3d").params["floor"] == "local"
    assert [technique("dtw_3d", floor=v).params["floor"] for v in (True, False, "Local", " clip ")] == \
        ["clip", "none", "local", "clip"]
    assert technique("dtw_3d", floor=True).cache_key() == technique("dtw_3d", floor="clip").cache_key()
    assert len({str(technique("dtw_3d", floor=f).cache_key()) for f in FLOORS}) == 3
    assert technique("dtw_3d", floor=None).params["floor"] == "none"
    for bad in ("ground", 1, 2.5):
        with pytest.raises(ParameterError, match="floor"):
            technique("dtw_3d", floor=bad)


def test_a_long_querys_searched_part_stands_on_the_ground_of_the_whole_query(amc_path):
    tech = technique("dtw_3d")                        # floor="local", max_query_seconds=8
    qd = motion_data(load_clip(amc_path("60_02")), 30, 1, 1500)
    part = tech.active_part(Query(qd)).data
    assert part.whole is qd and 0 < part.offset and part.frame_count == 240
    assert np.array_equal(part.positions, qd.positions[part.offset:part.offset + 240])
    assert np.allclose(tech._positions(part), tech._positions(qd)[part.offset:part.offset + 240], atol=1e-12)
    inner = part.segment(int(part.frame_map[10]), int(part.frame_map[50]))   # a segment of a segment
    assert inner.whole is qd and inner.offset == part.offset + 10
    assert np.allclose(tech._positions(inner), tech._positions(qd)[inner.offset:inner.offset + 41], atol=1e-12)


@pytest.mark.parametrize("tname", ["dtw_3d", "dtw_quat"])
def test_a_search_draws_its_query_once_and_an_edited_query_afresh(real_entries, monkeypatch, tname):
    from motion_index.indexers.dtw import dtw_3d, dtw_quat, per_search
    (techs, clips) = real_entries
    entries = techs[tname][1]
    tech = technique(tname)
    qd = motion_data(clips["35_01"], 30, 41, 280)
    drawn = []
    if tname == "dtw_3d":       # the limbs redrawn and the ground found
        plain = dtw_3d.DTW3D._positions
        monkeypatch.setattr(dtw_3d.DTW3D, "_positions", lambda self, data: drawn.append(data is qd) or plain(self, data))
    else:                       # the joints' rotations relative to their parents
        plain = dtw_quat.relative_rotations
        monkeypatch.setattr(dtw_quat, "relative_rotations", lambda world, parents: drawn.append(world is qd.world)
                            or plain(world, parents))
    first = tech.search(Query(qd), entries, top=10)
    assert len(first) == 10 and len(entries) > 10
    # once: every candidate's rescoring and dtw_3d's two-way side reused the searched arrays
    # (without the scope: once per candidate, 17 here)
    assert sum(drawn) == 1
    with per_search.one_search():
        kept = tech._query_positions(qd, False) if tname == "dtw_3d" else tech._query_quats(qd, [0, 1], False)
        again = tech._query_positions(qd, False) if tname == "dtw_3d" else tech._query_quats(qd, [0, 1], False)
        assert kept is again
        with pytest.raises(ValueError):
            kept[0, 0, 0] = 1.0                      # read-only: no caller can change the kept copy
    outside = (lambda: tech._query_positions(qd, False)) if tname == "dtw_3d" else (lambda: tech._query_quats(qd, [0, 1], False))
    assert outside() is not outside()                # no scope: computed afresh
    # the same query object edited in place between searches is searched as edited: the result
    # equals that of a fresh technique (nothing kept from the first search)
    if tname == "dtw_3d":
        qd.positions[:, :, 2] += 0.3
        qd.positions[:, :, 0] *= -1.0
    else:
        qd.world[:, :, 1:] *= -1.0                   # every rotation inverted
    again = tech.search(Query(qd), entries, top=10)
    fresh = technique(tname).search(Query(qd), entries, top=10)
    assert [(m.clip, m.score, m.start, m.end) for m in again] == [(m.clip, m.score, m.start, m.end) for m in fresh]
    assert [m.score for m in again] != [m.score for m in first]
