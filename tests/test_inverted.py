"""Inverted lists, exact and fuzzy hits and ranked DTW against naive searches; the technique on real data."""

import numpy as np
import pytest

from motion_index.indexers import technique
from motion_index.indexers.base import Query
from motion_index.indexers.entries import Entry
from motion_index.indexers.relational.inverted import FSegmentIndex, hamming, popcount, segment
from motion_index.indexers.motion_data import MotionData, motion_data
from motion_index.io_amc.clip import load_clip


def random_library(rng, n_clips=6, alphabet=4, max_len=40):
    """Per-clip frame codes with runs, and their segment sequences."""
    clips = []
    for _ in range(n_clips):
        n = int(rng.integers(0, max_len))
        clips.append(np.repeat(rng.integers(0, alphabet, size=n).astype(np.uint64), rng.integers(1, 4, size=n)))
    return clips


def naive_segments(codes):
    seq = []
    for c in codes:
        if not seq or seq[-1] != c:
            seq.append(int(c))
    return seq


def naive_exact(clips, query):
    """(clip, segment index in clip) of every occurrence of query in a clip's segment sequence."""
    out = set()
    for ci, c in enumerate(clips):
        seq = naive_segments(c)
        for k in range(len(seq) - len(query) + 1):
            if seq[k:k + len(query)] == list(query):
                out.add((ci, k))
    return out


def naive_fuzzy(clips, values, masks):
    """Greedy grouping straight from the definition, one start at a time."""
    ok = lambda code, n: (code ^ int(values[n])) & int(masks[n]) == 0
    out = set()
    for ci, c in enumerate(clips):
        seq = naive_segments(c)
        for k in range(len(seq)):
            if k > 0 and ok(seq[k - 1], 0):
                continue
            pos, good = k, True
            for n in range(len(values)):
                if pos >= len(seq) or not ok(seq[pos], n):
                    good = False
                    break
                while pos + 1 < len(seq) and ok(seq[pos + 1], n):
                    pos += 1
                pos += 1
            if good:
                out.add((ci, k, pos - 1))
    return out


def located(index, positions):
    return {(int(index.clip[p]), int(p - index.offsets[index.clip[p]])) for p in positions}


def test_segments_are_maximal_runs():
    rng = np.random.default_rng(0)
    for codes in random_library(rng, 20):
        starts, seg = segment(codes)
        assert list(seg) == naive_segments(codes)
        assert all(codes[s] != codes[s - 1] for s in starts[1:]) and (len(codes) == 0 or starts[0] == 0)


def test_popcount():
    x = np.array([0, 1, 2 ** 63 + 5, 2 ** 64 - 1], dtype=np.uint64)
    assert list(popcount(x)) == [bin(int(v)).count("1") for v in x]


def test_inverted_lists_hold_every_segment_once():
    clips = random_library(np.random.default_rng(1))
    idx = FSegmentIndex.from_arrays(clips)
    lists = [idx.inverted_list(v) for v in range(4)]
    allpos = np.sort(np.concatenate(lists))
    assert (allpos == np.arange(len(idx))).all()
    for v, lst in enumerate(lists):
        assert (np.diff(lst) > 0).all() and (idx.codes[lst] == v).all()


def test_exact_hits_equal_naive_subsequence_search():
    rng = np.random.default_rng(2)
    for trial in range(60):
        clips = random_library(rng, n_clips=int(rng.integers(1, 8)), alphabet=int(rng.integers(2, 5)))
        idx = FSegmentIndex.from_arrays(clips)
        seqs = [naive_segments(c) for c in clips]
        queries = [list(rng.integers(0, 4, size=int(rng.integers(1, 4))))]
        nonempty = [s for s in seqs if s]
        if nonempty:  # also substrings of the library, some long
            s = nonempty[int(rng.integers(len(nonempty)))]
            a = int(rng.integers(len(s)))
            queries.append(s[a:a + int(rng.integers(1, 8))])
        for q in queries:
            assert located(idx, idx.exact_hits(q)) == naive_exact(clips, q), (trial, q)


def test_no_hit_crosses_a_clip_boundary():
    clips = [np.array([1, 2], dtype=np.uint64), np.array([3, 4], dtype=np.uint64)]
    idx = FSegmentIndex.from_arrays(clips)
    assert len(idx.exact_hits([2, 3])) == 0
    assert located(idx, idx.exact_hits([3, 4])) == {(1, 0)}


def admissible_query(rng, n, bits):
    values, masks = [], []
    while len(values) < n:
        v, m = int(rng.integers(0, 2 ** bits)), int(rng.integers(1, 2 ** bits))
        if values and ((v ^ values[-1]) & m & masks[-1]) == 0:
            continue
        values.append(v)
        masks.append(m)
    return np.array(values, dtype=np.uint64), np.array(masks, dtype=np.uint64)


def test_fuzzy_hits_equal_naive_greedy_grouping():
    rng = np.random.default_rng(3)
    total = 0
    for trial in range(80):
        clips = random_library(rng, n_clips=5, alphabet=16, max_len=60)
        idx = FSegmentIndex.from_arrays(clips)
        values, masks = admissible_query(rng, int(rng.integers(1, 4)), 4)
        first, last = idx.fuzzy_hits(values, masks)
        got = {(int(idx.clip[f]), int(f - idx.offsets[idx.clip[f]]), int(l - idx.offsets[idx.clip[f]]))
               for f, l in zip(first, last)}
        expected = naive_fuzzy(clips, values, masks)
        assert got == expected, trial
        total += len(expected)
    assert total > 20  # the comparison saw real hits


def test_fuzzy_with_full_masks_is_exact_and_constant_mask_is_exact_on_masked_index():
    rng = np.random.default_rng(4)
    for _ in range(30):
        clips = random_library(rng, n_clips=5, alphabet=8, max_len=50)
        idx = FSegmentIndex.from_arrays(clips)
        seq = naive_segments(clips[0]) or [1]
        q = np.array(seq[:3], dtype=np.uint64)
        first, _ = idx.fuzzy_hits(q, np.uint64(7))
        assert sorted(first) == sorted(idx.exact_hits(q))
        m = np.uint64(5)
        mq = segment(q & m)[1]
        f2, _ = idx.fuzzy_hits(mq, m)
        lib = idx.masked(m)
        # same hits, one seen on the original segments, one on the merged ones
        a = {(int(idx.clip[f]), int(idx.rows[f])) for f in f2}
        b = {(int(lib.clip[h]), int(lib.rows[h])) for h in lib.exact_hits(mq)}
        assert a == b


def test_inadmissible_fuzzy_query_is_refused():
    idx = FSegmentIndex.from_arrays([np.array([1, 2], dtype=np.uint64)])
    with pytest.raises(ValueError, match="admissible"):
        idx.fuzzy_hits([1, 3], [1, 1])


def brute_dtw(cost):
    """Textbook subsequence DTW on a dense (N, L) cost matrix: min over the last row."""
    n, m = cost.shape
    c = np.full((n, m), np.inf)
    for j in range(m):
        c[0, j] = cost[0, j]
    for i in range(1, n):
        for j in range(m):
            best = c[i - 1, j]
            if j > 0:
                best = min(best, c[i - 1, j - 1], c[i, j - 1])
            c[i, j] = cost[i, j] + best
    return c[n - 1].min() if m else np.inf


def test_ranked_dtw_equals_textbook_subsequence_dtw_per_clip():
    rng = np.random.default_rng(5)
    for trial in range(25):
        clips = random_library(rng, n_clips=5, alphabet=16, max_len=25)
        idx = FSegmentIndex.from_arrays(clips)
        q = rng.integers(0, 16, size=int(rng.integers(1, 7))).astype(np.uint64)
        mask = np.uint64(15 if trial % 2 else 11)
        w = rng.uniform(0.5, 2.0, size=len(q)) if trial % 3 == 0 else None
        score, first, last = idx.dtw(q, mask, w)
        for ci, c in enumerate(clips):
            seq = np.array(naive_segments(c), dtype=np.uint64)
            if len(seq) == 0:
                assert score[ci] == np.inf and first[ci] == -1
                continue
            diff = (q[:, None] ^ seq[None]) & mask
            cost = np.vectorize(lambda x: bin(int(x)).count("1"))(diff) / bin(int(mask)).count("1")
            if w is not None:
                cost = cost * w[:, None]
            assert score[ci] == pytest.approx(brute_dtw(cost) / len(q), abs=1e-9), trial
            # the reported location holds an optimal path
            a, b = first[ci] - idx.offsets[ci], last[ci] - idx.offsets[ci]
            assert 0 <= a <= b < len(seq)
            assert brute_dtw(cost[:, a:b + 1]) / len(q) == pytest.approx(score[ci], abs=1e-9)


def test_pruned_top_k_equals_the_full_ranking_and_bounds_hold():
    rng = np.random.default_rng(7)
    for trial in range(20):
        clips = random_library(rng, n_clips=40, alphabet=64, max_len=30)
        idx = FSegmentIndex.from_arrays(clips)
        q = rng.integers(0, 64, size=int(rng.integers(1, 9))).astype(np.uint64)
        mask = np.uint64(63)
        score, first, last = idx.dtw(q, mask)
        lb = idx.lower_bounds(q, mask)
        ok = np.isfinite(score)
        assert (lb[ok] <= score[ok] + 1e-12).all() and (np.isinf(lb) == ~ok).all()
        for top in (1, 3, 10):
            best, s, f, l = idx.dtw_top(q, mask, top, batch=2)
            want = np.sort(score[ok])[:top]
            assert s == pytest.approx(want), trial
            assert (score[best] == s).all() and (first[best] == f).all() and (last[best] == l).all()


def _full_top(idx, q, mask, top, w=None):
    """The plain full computation's top k: every clip's DTW, ranked by (score, clip number)."""
    score, first, last = idx.dtw(q, mask, w)
    ok = np.flatnonzero(np.isfinite(score))
    best = ok[np.lexsort((ok, score[ok]))][:top]
    return best, score[best], first[best], last[best]


@pytest.mark.parametrize("weights", [None, "int", "float"])
def test_pruned_top_k_equals_the_full_computation_with_ties_and_weights(weights):
    """Clips repeated (some with one bit flipped) make many tied and near scores; the pruned
    search must return the very clips, scores and locations of the full computation, with ties
    broken by clip number. Costs are checked against the textbook DTW too."""
    rng = np.random.default_rng(11)
    for trial in range(30):
        base = random_library(rng, n_clips=8, alphabet=32, max_len=30)
        clips = []
        for k in range(4):
            for c in base:
                c = c.copy()
                if k and len(c) and rng.random() < 0.5:
                    c[rng.integers(len(c))] ^= np.uint64(1 << int(rng.integers(5)))
                clips.append(c)
        idx = FSegmentIndex.from_arrays(clips)
        src = clips[int(rng.integers(len(clips)))]
        seg = segment(src)[1]
        if len(seg) == 0:
            continue
        a = int(rng.integers(len(seg)))
        q = seg[a:a + int(rng.integers(1, 8))].copy()
        q[rng.random(len(q)) < 0.3] ^= np.uint64(4)
        mask = np.uint64(31 if trial % 3 else 23)  # 23: library bits outside the mask
        w = None
        if weights == "int":
            w = rng.integers(1, 5, size=len(q))
        elif weights == "float":
            w = rng.uniform(0.5, 2.0, size=len(q))
        for top in (1, 3, 10, 40):
            got = idx.dtw_top(q, mask, top, w)
            want = _full_top(idx, q, mask, top, w)
            assert list(got[0]) == list(want[0]), (trial, top)
            if weights == "float":
                assert got[1] == pytest.approx(want[1], rel=1e-12, abs=1e-12)
            else:
                assert (got[1] == want[1]).all()
            assert (got[2] == want[2]).all() and (got[3] == want[3]).all()
        # the scores themselves against the textbook recursion
        c = int(want[0][0])
        segs = np.array(naive_segments(clips[c]), dtype=np.uint64)
        cost = np.vectorize(lambda x: bin(int(x)).count("1"))((q[:, None] ^ segs[None]) & mask).astype(float)
        if w is not None:
            cost = cost * np.asarray(w, dtype=float)[:, None]
        care = bin(int(mask)).count("1")
        assert want[1][0] == pytest.approx(brute_dtw(cost) / (len(q) * care), abs=1e-12)


def test_hamming_and_capped_bounds_against_brute_force():
    rng = np.random.default_rng(12)
    codes = rng.integers(0, 2 ** 39, size=500).astype(np.uint64)
    q = rng.integers(0, 2 ** 39, size=7).astype(np.uint64)
    mask = np.uint64(2 ** 39 - 1 - 2 ** 17)
    want = [[bin((int(a) ^ int(b)) & int(mask)).count("1") for b in codes] for a in q]
    assert (hamming(q, codes, mask) == np.array(want)).all()
    clips = random_library(rng, n_clips=30, alphabet=256, max_len=30)
    idx = FSegmentIndex.from_arrays(clips)
    q = rng.integers(0, 256, size=6).astype(np.uint64)
    for radius in (0, 1, 2, 3):
        lb = idx.capped_bounds(q, np.uint64(255), None, radius=radius)
        score, _, _ = idx.dtw(q, np.uint64(255))
        ok = np.isfinite(score)
        assert (lb[ok] <= score[ok] * len(q) * 8 + 1e-9).all() and (np.isinf(lb) == ~ok).all()
        r = radius
        for ci in np.flatnonzero(ok):  # the bound is exactly the capped per-row minimum
            segs = np.array(naive_segments(clips[ci]), dtype=np.uint64)
            d = hamming(q, segs, np.uint64(255)).min(axis=1)
            assert lb[ci] == np.minimum(d, r + 1).sum()


def test_ranked_finds_a_planted_copy_first():
    rng = np.random.default_rng(6)
    clips = [rng.integers(0, 2 ** 19, size=300).astype(np.uint64) for _ in range(8)]
    query = rng.integers(0, 2 ** 19, size=40).astype(np.uint64)
    clips[5] = np.concatenate([clips[5][:100], np.repeat(query, 2), clips[5][100:]])
    idx = FSegmentIndex.from_arrays(clips)
    qseg = segment(query)[1]
    score, first, last = idx.dtw(qseg, np.uint64(2 ** 19 - 1))
    assert np.argmin(score) == 5 and score[5] == 0
    assert idx.rows[first[5]] == 100 and idx.ends[last[5]] == 179
    assert score[np.arange(8) != 5].min() > 0.2


# --- the technique on real data ----------------------------------------------------------------

WALKS = ["35_02", "35_03", "07_01", "16_15", "02_01"]
OTHERS = ["01_02", "01_03", "60_01", "05_04", "131_07"]  # climb, climb, salsa, ballet, jump
STILL = {"60_01", "05_04", "131_07"}  # no walking anywhere in them


@pytest.fixture(scope="module")
def library(amc_path):
    clips = {c: load_clip(str(amc_path(c))) for c in WALKS + OTHERS + ["35_01"]}
    return clips, {c: motion_data(clip) for c, clip in clips.items()}


def entries_for(t, library, names):
    clips, datas = library
    return [Entry(n, str(clips[n].path), t.features(datas[n]), datas[n].frame_map, clips[n].frame_count)
            for n in names]


def walk_query(library):
    clips, _ = library
    return Query(motion_data(clips["35_01"], start=1, end=240), "35_01", 1, 240, "walk")


@pytest.mark.parametrize("params", [{}, {"feature_set": "mueller39", "weighting": "frames"}])
def test_walk_query_ranks_walks_above_climbs(library, params):
    """Walks rank above salsa, ballet and jumping, and on average above the climbing clips. The
    playground clips ("climb") also hold walks between the climbs, so any climbing clip that ranks
    among the walks must owe it to such a walk: its best location has the root moving at walking
    speed at standing height."""
    t = technique("features", **params)
    ranking = t.search(walk_query(library), entries_for(t, library, WALKS + OTHERS), top=None)
    assert len(ranking) == len(WALKS + OTHERS)
    order = [m.clip for m in ranking]
    last_walk = max(order.index(w) for w in WALKS)
    assert last_walk < min(order.index(c) for c in STILL), order
    assert np.mean([order.index(w) for w in WALKS]) < np.mean([order.index(c) for c in ("01_02", "01_03")])
    scores = [m.score for m in ranking]
    assert scores == sorted(scores)
    for m in ranking:
        assert 1 <= m.start <= m.end <= load_frames(library, m.clip)
    top = t.search(walk_query(library), entries_for(t, library, WALKS + OTHERS), top=4)  # pruned path
    assert [m.score for m in top] == scores[:4]
    assert [(m.start, m.end) for m in top] == [(m.start, m.end) for m in ranking[:4]] or scores[3] == scores[4]
    for m in ranking[:last_walk]:
        if m.clip in ("01_02", "01_03"):
            seg = motion_data(library[0][m.clip], start=m.start, end=m.end)
            root = seg.positions[:, 0]
            speed = np.linalg.norm(np.diff(root[:, :2], axis=0), axis=1).mean() * seg.fps
            assert speed > 0.8 and np.ptp(root[:, 2]) < 0.1, (m, speed)


@pytest.mark.parametrize("params", [{}, {"weighting": "frames"}, {"feature_set": "mueller39"}])
def test_pruned_search_equals_plain_search_on_real_clips(library, params):
    """2-second queries cut from real clips against the clips repeated three times (exact ties):
    the pruned top 10 has the very clips, scores and locations of the plain full computation."""
    t = technique("features", **params)
    one = entries_for(t, library, WALKS + OTHERS)
    entries = [Entry(f"{e.clip}#{k}", e.path, e.features, e.frame_map, e.frames) for k in range(3) for e in one]
    clips, _ = library
    for name, start in (("35_01", 1), ("07_01", 60), ("60_01", 400), ("01_02", 900), ("131_07", 100)):
        q = Query(motion_data(clips[name], start=start, end=start + 239), name, start, start + 239)
        got = [(m.clip, m.score, m.start, m.end) for m in t.search(q, entries, top=10)]
        want = [(m.clip, m.score, m.start, m.end) for m in t._search_plain(q, entries, 10)]
        assert got == want, name
        full = t._search_plain(q, entries, None)
        assert [m.clip for m in full[:10]] == [g[0] for g in got]


def load_frames(library, clip):
    return library[0][clip].frame_count


def test_planted_query_in_a_real_clip_is_found_first_and_localised(library):
    """A salsa clip with the walk query's frames spliced in at file frames 401..640."""
    clips, datas = library
    t = technique("features")
    q = walk_query(library)
    host = datas["60_01"]
    cut = 100  # rows at 30 fps = file frames 1..397 (every 4th)
    pos = np.concatenate([host.positions[:cut], q.data.positions, host.positions[cut:]])
    rest = q.data.rest_offsets  # the query's own skeleton, so its features carry over exactly
    n = len(pos)
    fm = 1 + 4 * np.arange(n)
    planted = MotionData(host.joint_names, pos, np.zeros((n, 31, 4)), np.zeros((n, 31, 4)), 30.0, fm, rest, "planted")
    for set_name, mode in [(s, m) for s in ("thesis19", "mueller39") for m in ("ranked", "exact", "fuzzy")]:
        t = technique("features", mode=mode, feature_set=set_name)
        entries = entries_for(t, library, WALKS + OTHERS)
        entries.append(Entry("planted", "", t.features(planted), fm, int(fm[-1])))
        ranking = t.search(q, entries, top=None)
        best = [m for m in ranking if m.clip == "planted"][0]
        # first, or tied for first (a walk of the query's own subject can hold the same sequence)
        assert best.score == ranking[0].score and best.match, (mode, ranking[:3])
        # the location covers the spliced frames (the first and last query segments may run on)
        assert abs(best.start - fm[cut]) <= 4 * 12 and abs(best.end - fm[cut + len(q.data.positions) - 1]) <= 4 * 12, \
            (mode, best)


def test_whole_clip_query_has_an_exact_hit_in_itself(library):
    clips, datas = library
    t = technique("features", mode="exact")
    entries = entries_for(t, library, ["35_02", "01_02", "35_03"])
    q = Query(datas["35_02"], "35_02")
    res = t.search(q, entries, top=None)
    assert res[0].clip == "35_02" and res[0].match and res[0].score < 1
    assert (res[0].start, res[0].end) == (1, entries[0].frames)  # the whole file, to its last frame
    assert not any(m.match for m in res[1:])


def test_body_part_query_ignores_the_other_part(library):
    """Raise both hands over the head in a copy of the query: a lower-body search still sees a
    perfect match, a whole-body one does not."""
    clips, datas = library
    t = technique("features")
    q = walk_query(library)
    pos = q.data.positions.copy()
    names = q.data.joint_names
    head = pos[:, names.index("head")]
    for side in "lr":
        for b in ("radius", "wrist", "hand", "fingers", "thumb"):
            pos[:, names.index(side + b)] = head + [0.2 if side == "l" else -0.2, 0, 0.3]
    d = q.data
    changed = MotionData(names, pos, d.world, d.local, d.fps, d.frame_map, d.rest_offsets, "hands_up")
    entries = entries_for(t, library, ["01_02", "60_01"])
    entries.append(Entry("hands_up", "", t.features(changed), d.frame_map, 240))
    lower = t.search(q, entries, top=None, joints="lower")
    full = t.search(q, entries, top=None)
    assert lower[0].clip == "hands_up" and lower[0].score == 0
    assert [m for m in full if m.clip == "hands_up"][0].score > 0
    with pytest.raises(ValueError, match="body part"):
        technique("features", care=["relbow_bent"]).search(q, entries, joints="lower")


def test_stored_features_are_plain_arrays(tmp_path, library):
    t = technique("features", feature_set="mueller39")
    feats = t.features(library[1]["35_01"])
    for k, v in feats.items():
        assert isinstance(v, np.ndarray) and v.dtype != object
        np.save(tmp_path / f"{k}.npy", v)
        assert (np.load(tmp_path / f"{k}.npy", allow_pickle=False) == v).all()
    assert feats["codes"].dtype == np.uint64 and len(feats["codes"]) == len(library[1]["35_01"].positions)
    assert t.cache_key() == {"feature_set": "mueller39", "hysteresis": True}


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="mode"):
        technique("features", mode="fast")
    with pytest.raises(ValueError, match="feature set"):
        technique("features", feature_set="all")
    with pytest.raises(ValueError, match="unknown parameter"):
        technique("features", window=3)
