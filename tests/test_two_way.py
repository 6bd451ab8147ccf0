"""Two-way scores (indexers/dtw/two_way.py) against a reference written out from the formula in
float64 with the textbook recurrence, on real clips; the batched kernel against the textbook DTW;
the fast path against the complete ranking; ``two_way=0`` is the one-way search."""

import dataclasses
import hashlib

import numpy as np
import pytest

from motion_index.indexers import Query, technique
from motion_index.indexers.dtw import two_way as TW
from motion_index.indexers.dtw import local_costs as lc
from motion_index.indexers.dtw.dtw_3d import cloud_distance_f64
from motion_index.indexers.dtw.technique import most_active_window
from motion_index.indexers.dtw._kernels import accumulate, motion_weights
from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc.clip import load_clip

LIBRARY = ["35_01", "16_15", "05_04", "09_06", "60_01", "131_07", "07_01"]


def textbook_cost(C):
    """Open-begin, open-end DTW by the textbook double loop, divided by the row count."""
    C = np.asarray(C, np.float64)
    n, m = C.shape
    acc = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            if i == 0:
                acc[i, j] = C[i, j]
                continue
            best = acc[i - 1, j]
            if j > 0:
                best = min(best, acc[i - 1, j - 1], acc[i, j - 1])
            acc[i, j] = C[i, j] + best
    return acc[-1].min() / n


def test_batched_costs_equal_the_textbook_recurrence():
    rng = np.random.default_rng(3)
    mats = [rng.random((rng.integers(1, 30), rng.integers(1, 40))) for _ in range(25)]
    want = [textbook_cost(C) for C in mats]
    assert TW.best_costs(mats, np.float64) == pytest.approx(want, rel=1e-12)
    assert TW.best_costs(mats) == pytest.approx(want, rel=1e-5)      # float32, the default
    assert len(TW.best_costs([])) == 0


@pytest.fixture(scope="module")
def library(amc_path):
    tech = technique("dtw_3d", poses=0.0, two_way=0.5, hub=0.0)
    entries = entries_from_paths(tech, [amc_path(n) for n in LIBRARY])
    return tech, entries


def reference(tech, entries, qd, r):
    """Two-way scores by the formula of two_way.py, each cost from float64 point clouds and the
    textbook recurrence."""
    qpos = tech.features(qd)["positions"]
    qcols = [list(qd.joint_names).index(j) for j in tech.default_joints]
    return reference_of(tech, entries, qpos[:, qcols], qd.fps, r)


def reference_of(tech, entries, qpos, fps, r, own=None):
    """The same for query positions ``qpos`` (frames, default joints); ``own``: the library clip
    the query comes from, whose reference piece is left out of the query's spread."""
    names = [str(s) for s in entries[0].features["joint_names"]]
    idx = [names.index(j) for j in tech.default_joints]
    w = np.full(len(idx), 1.0 / len(idx))
    seconds = tech.params["max_query_seconds"]

    def clouds(pos, cols):
        return lc.window_clouds(np.asarray(pos, np.float64)[:, cols], 0, 1)

    def weights(c):
        return motion_weights(lambda a, b: lc.cloud_pair_distance(c[a], c[b], w), len(c), fps)

    def cost(a, b, rw):  # the row method, itself checked against the textbook in test_dtw
        C = cloud_distance_f64(a, b, w) * rw[:, None]
        return accumulate(C, True)[-1].min() / len(C)

    def active(pos):
        m = int(round(seconds * fps))
        if len(pos) <= m:
            return pos
        a = most_active_window(pos, m)
        return pos[a:a + m]

    order = sorted(range(len(entries)), key=lambda k: hashlib.sha1(entries[k].clip.encode()).hexdigest())[:16]
    pieces = []
    for k in order:
        pos = entries[k].features["positions"][:, idx]
        m = min(len(pos), int(round(8.0 * fps)))
        a = (len(pos) - m) // 2
        pieces.append(clouds(pos[a:a + m], slice(None)))
    parts = [clouds(active(e.features["positions"][:, idx]), slice(None)) for e in entries]
    stats = []
    for k, part in enumerate(parts):
        c = np.array([cost(part, p, weights(part)) for j, p in zip(order, pieces) if j != k])
        stats.append((c.mean(), c.std()))
    q = clouds(active(qpos), slice(None))
    whole = clouds(qpos, slice(None))
    r = r * min(1.0, len(qpos) / (seconds * fps))
    fwd_ref = np.array([cost(q, p, weights(q)) for j, p in zip(order, pieces) if entries[j].clip != own])
    mu_q, sd_q = fwd_ref.mean(), fwd_ref.std()
    out = {}
    for k, e in enumerate(entries):
        forward = cost(q, clouds(e.features["positions"][:, idx], slice(None)), weights(q))
        back = cost(parts[k], whole, weights(parts[k]))
        out[e.clip] = (1 - r) * (forward - mu_q) / sd_q + r * (back - stats[k][0]) / stats[k][1]
    return out


@pytest.mark.parametrize("clip,start,end", [("35_02", 1, 200),      # short: the reverse weight shrinks
                                            ("60_02", 1, 1500)])    # longer than its active part
def test_two_way_scores_follow_the_formula(library, amc_path, clip, start, end):
    tech, entries = library
    qd = motion_data(load_clip(amc_path(clip)), 30, start, end)      # not in the library
    got = tech.search(Query(qd), entries, top=None)
    want = reference(tech, entries, qd, 0.5)
    assert sorted(m.clip for m in got) == sorted(LIBRARY)
    for m in got:  # float32 local costs in the search, float64 here
        assert m.score == pytest.approx(want[m.clip], abs=2e-3)
    assert [m.clip for m in got] == sorted(want, key=want.get)
    assert [m.score for m in got] == sorted(m.score for m in got)


def test_hub_correction_follows_its_definition(library, amc_path):
    """With ``hub`` = a, every score is the two-way score minus a times the clip's hubness: the
    mean of its five lowest two-way scores with the middle 4 s of every other clip as the query
    (all seven clips are hub pieces here), each from the float64 reference; the matched frames and
    the decisions stay the forward search's."""
    tech, entries = library
    names = [str(s) for s in entries[0].features["joint_names"]]
    idx = [names.index(j) for j in tech.default_joints]
    fps = 30
    seed_scores = {e.clip: [] for e in entries}
    for p in entries:
        pos = p.features["positions"][:, idx]
        m = min(len(pos), int(round(4.0 * fps)))
        a = (len(pos) - m) // 2
        for clip, s in reference_of(tech, entries, pos[a:a + m], fps, 0.5, own=p.clip).items():
            if clip != p.clip:
                seed_scores[clip].append(s)
    hubness = {c: np.mean(sorted(v)[:5]) for c, v in seed_scores.items()}
    assert all(len(v) == len(entries) - 1 for v in seed_scores.values())
    qd = motion_data(load_clip(amc_path("60_02")), 30, 1, 1500)
    want = reference(tech, entries, qd, 0.5)
    plain = tech.search(Query(qd), entries, top=None)
    for a in (0.5, 1.0):
        got = technique("dtw_3d", poses=0.0, two_way=0.5, hub=a).search(Query(qd), entries, top=None)
        for m in got:
            assert m.score == pytest.approx(want[m.clip] - a * hubness[m.clip], abs=4e-3)
        assert [m.score for m in got] == sorted(m.score for m in got)
        assert {(m.clip, m.start, m.end, m.match) for m in got} == {(m.clip, m.start, m.end, m.match) for m in plain}


def test_hub_correction_needs_a_weight_from_0_to_2_and_changes_only_the_search():
    from motion_index.io_amc.errors import ParameterError
    for bad in (-0.1, 2.5, True, "0.5"):
        with pytest.raises(ParameterError, match="hub"):
            technique("dtw_3d", hub=bad)
    assert technique("dtw_3d", hub=0.0).cache_key() == technique("dtw_3d", hub=0.7).cache_key()


@pytest.mark.parametrize("hub", [0.0, 0.5])
def test_fast_path_equals_the_complete_ranking(library, amc_path, hub):
    _, entries = library
    tech = technique("dtw_3d", poses=0.0, two_way=0.5, hub=hub)
    prepared = tech.prepare(entries)
    for clip, a, b in (("35_02", 1, 200), ("60_02", 300, 540), ("07_01", 1, 316)):
        q = Query(motion_data(load_clip(amc_path(clip)), 30, a, b), clip=clip)
        full = tech.search(q, prepared, top=None)
        for top in (1, 3, len(entries)):
            got = tech.search(q, prepared, top=top)
            assert [m.clip for m in got] == [m.clip for m in full[:top]]
            assert [m.score for m in got] == pytest.approx([m.score for m in full[:top]], rel=1e-9)
            assert [(m.start, m.end) for m in got] == [(m.start, m.end) for m in full[:top]]


def test_zero_weight_is_the_one_way_search(library, amc_path):
    _, entries = library
    qd = motion_data(load_clip(amc_path("35_02")), 30, 1, 200)
    one = technique("dtw_3d", poses=0.0, two_way=0.0)
    got = one.search(Query(qd), entries, top=None)
    plain = one._forward_plain(Query(qd), entries, None, None)
    assert [(m.clip, m.score) for m in got] == [(m.clip, m.score) for m in plain]


def test_the_query_clip_piece_is_left_out_of_its_spread(library, amc_path):
    """A library clip searched as a query would find itself among the reference pieces at cost
    ~0; its spread is measured on the other pieces only."""
    tech, entries = library
    state = tech.prepare(entries).state.two_way
    k = next(i for i, e in enumerate(entries) if e.clip == "07_01")
    assert k in state.order
    qd = motion_data(load_clip(amc_path("07_01")), 30)
    idx, w = tech._joints(tech._names(entries[0]), None)
    q = tech.active_part(Query(qd, clip="07_01"))
    side = tech.cost_side(tech.features(q.data), tech.query_indices(q.data, idx), w)
    rw = tech.row_weights(q.data, idx, w)
    with_own = state.query_spread(tech, side, rw)
    without = state.query_spread(tech, side, rw, "07_01")
    assert without[0] > with_own[0]


def test_two_way_needs_a_weight_between_0_and_1():
    from motion_index.io_amc.errors import ParameterError
    for bad in (-0.1, 1.5):
        with pytest.raises(ParameterError, match="two_way"):
            technique("dtw_3d", poses=0.0, two_way=bad)


def test_two_way_scores_do_not_depend_on_where_the_actor_stands_or_faces(library, amc_path):
    tech, entries = library
    qd = motion_data(load_clip(amc_path("60_02")), 30, 300, 700)
    before = tech.search(Query(qd), entries, top=None)
    a = 1.0
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    qd.positions = qd.positions @ R.T + np.array([3.0, -2.0, 0.0])
    after = tech.search(Query(qd), entries, top=None)
    assert [m.clip for m in after] == [m.clip for m in before]
    assert [m.score for m in after] == pytest.approx([m.score for m in before], abs=1e-4)  # float32 products


def test_hubness_pruning_equals_scoring_every_piece(amc_path):
    """The row loop is skipped for pieces whose lower bound cannot be among a clip's five best;
    on 20 clips (19 pieces for each) the result equals every piece scored."""
    names = ["35_01", "35_02", "16_15", "17_10", "05_04", "05_05", "09_06", "60_01", "60_02", "131_07",
             "131_05", "07_01", "07_02", "01_01", "02_01", "03_01", "143_35", "49_08", "55_02", "18_15"]
    tech = technique("dtw_3d", poses=0.0, two_way=0.5, hub=0.25)
    entries = entries_from_paths(tech, [amc_path(n) for n in names])
    state = tech.prepare(entries).state.two_way
    ks = list(range(len(entries)))
    state.hubness(tech, ks, 0.5, 8.0)
    sd = state.seeds(tech)
    e = sd["edges"]
    rs = 0.5 * np.minimum(1.0, sd["sizes"] / (8.0 * state.fps))
    for k in ks:
        C = TW._weighted(tech.side_cost(sd["side"], tech.cost_side(entries[k].features, state.idx, state.w)), sd["rw"])
        side, rw = state.active(tech, k)
        R = TW._weighted(tech.side_cost(side, sd["side"]), rw)
        # the row method in float64 (itself checked against the textbook in test_dtw)
        fwd = np.array([accumulate(C[a:b], True)[-1].min() / (b - a) for a, b in zip(e[:-1], e[1:])])
        back = np.array([accumulate(R[:, a:b], True)[-1].min() / len(R) for a, b in zip(e[:-1], e[1:])])
        scores = (1 - rs) * (fwd - sd["mu"]) / sd["sd"] + rs * (back - state.mu[k]) / state.sd[k]
        want = np.sort(scores[sd["clips"] != k])[:5].mean()
        assert state.hub[k] == pytest.approx(want, abs=1e-4)


def _same_part(a, b):
    """Two (side, row weights) pairs bit for bit alike (arrays, dtypes and shapes)."""
    (sa, ra), (sb, rb) = a, b
    pairs = list(zip(sa, sb)) + [(ra, rb)]
    return len(sa) == len(sb) and all(
        (x is None and y is None) or (x is not None and y is not None and np.asarray(x).dtype == np.asarray(y).dtype
                                      and np.array_equal(x, y)) for x, y in pairs)


def test_kept_active_parts_rank_as_a_fresh_state(library, amc_path, monkeypatch):
    """Each candidate's active part is cut once per state and kept: searches repeated and
    alternating between body parts rank exactly (clips, scores, frames) as a fresh state does for
    each search, and no search after a joint set's first cuts a part again."""
    _, entries = library
    tech = technique("dtw_3d")            # hub and poses on: every path that cuts active parts
    queries = [Query(motion_data(load_clip(amc_path("35_02")), 30, 1, 200)),
               Query(motion_data(load_clip(amc_path("60_02")), 30, 1, 1500))]
    order = [None, "legs", None, "upper", "legs", None, "upper"]
    cuts = []
    shipped = TW.active_rows
    monkeypatch.setattr(TW, "active_rows", lambda *a: cuts.append(1) or shipped(*a))
    kept, got = {}, []
    for joints in order:
        p = kept.setdefault(joints, tech.prepare(entries, joints))
        got.extend([dataclasses.astuple(m) for m in tech.search(q, p, top=4, joints=joints)] for q in queries)
    assert len(cuts) == len(kept) * len(entries)    # every clip is a candidate here, cut once per state
    for p in kept.values():
        assert len(p.state.two_way._active) == len(entries)
    want = []
    for joints in order:
        want.extend([dataclasses.astuple(m) for m in tech.search(q, tech.prepare(entries, joints), top=4,
                                                                  joints=joints)] for q in queries)
    assert got == want
    assert got[0] != got[2] and got[1] != got[3]    # the body parts score differently


def test_kept_active_parts_are_per_joints_weights_frame_rate_and_parameters(library):
    """One state asked in turn for the active parts of other joints, joint weights, frame rates and
    parameters gets each one's own, bit for bit what a fresh state cuts, however they alternate."""
    tech, entries = library
    state = tech.prepare(entries).state.two_way
    names = [str(s) for s in entries[0].features["joint_names"]]
    legs, w_legs = tech._joints(names, "legs")
    uneven = np.arange(1.0, len(state.w) + 1) / np.arange(1.0, len(state.w) + 1).sum()
    variants = [(tech, state.idx, state.w, 30.0), (tech, legs, w_legs, 30.0), (tech, state.idx, uneven, 30.0),
                (tech, state.idx, state.w, 24.0),
                (technique("dtw_3d", poses=0.0, hub=0.0, max_query_seconds=4.0), state.idx, state.w, 30.0),
                (technique("dtw_3d", poses=0.0, hub=0.0, weighting="none"), state.idx, state.w, 30.0)]
    fresh = [[TW.TwoWayState(t, entries, idx, w, fps).active(t, k) for k in range(len(entries))]
             for t, idx, w, fps in variants]
    for f in fresh[1:]:   # every variant differs from the first in some clip
        assert not all(_same_part(a, b) for a, b in zip(fresh[0], f))
    for i in [0, 1, 0, 2, 3, 4, 5, 1, 3, 0, 5, 2, 4]:
        t, state.idx, state.w, state.fps = variants[i]
        for k in range(len(entries)):
            assert _same_part(state.active(t, k), fresh[i][k]), (i, k)
    assert len(state._active) == len(variants) * len(entries)


def test_kept_active_parts_stay_within_their_budget(library, monkeypatch):
    """Beyond ACTIVE_BYTES the least recently used parts are dropped (and cut again when met)."""
    tech, entries = library
    state = tech.prepare(entries).state.two_way
    sizes = [sum(a.nbytes for a in (*side, rw)) for side, rw in
             (TW.TwoWayState(tech, entries, state.idx, state.w, state.fps).active(tech, k) for k in range(3))]
    monkeypatch.setattr(TW, "ACTIVE_BYTES", sizes[0] + sizes[1] + sizes[2] - 1)
    for k in (0, 1, 0, 2):
        state.active(tech, k)
    assert [key[0] for key in state._active] == [0, 2] and state._active_bytes == sizes[0] + sizes[2]
    side, rw = state.active(tech, 1)
    assert [key[0] for key in state._active] == [2, 1] and state._active_bytes <= TW.ACTIVE_BYTES
    assert not side[0].flags.writeable and not rw.flags.writeable
