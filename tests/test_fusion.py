"""Fusion against brute-force versions: reciprocal rank fusion and the sum of standard scores of the members' complete rankings."""

import numpy as np
import pytest

from motion_index.indexers import technique
from motion_index.indexers.base import Match, Query, Technique
from motion_index.indexers.registry import register
from motion_index.indexers.entries import Entry
from motion_index.indexers.fusion import competition_ranks
from motion_index.indexers.library.index import LibraryIndex
from motion_index.io_amc.clip import load_clip
from motion_index.io_amc.errors import ParameterError


class TableScores(Technique):
    """A member whose scores are a fixed table {clip: score}; it honours ``top`` like a real one."""

    defaults = {}
    table = {}
    seed_tables = {}  # {seed clip: table} for feedback queries (labelled "clip:start-end")
    threshold = 0.5

    def features(self, data):
        return {"x": np.zeros(1)}

    def search(self, query, prepared, top=10, joints=None):
        entries = self.prepared(prepared, joints).entries
        table = self.seed_tables[query.label.split(":")[0]] if ":" in query.label else self.table
        order = sorted(entries, key=lambda e: (table[e.clip] * (-1 if self.higher_is_better else 1), e.clip))
        ms = [Match(e.clip, table[e.clip],
                    (table[e.clip] >= self.threshold) if self.higher_is_better else
                    (table[e.clip] <= self.threshold), 1, 2, e.path) for e in order]
        return ms if top is None else ms[:top]


@register
class TableA(TableScores):
    name = "test_table_a"


@register
class TableB(TableScores):
    name = "test_table_b"
    higher_is_better = True


@register
class TableC(TableScores):
    name = "test_table_c"
    localises = True


def brute_force(tables, directions, k, weights=None):
    """sum_m w_m / (k + 1 + #clips strictly better in member m), written out pair by pair."""
    clips = sorted(tables[0])
    weights = weights or [1.0] * len(tables)
    fused = {}
    for c in clips:
        total = 0.0
        for table, higher, w in zip(tables, directions, weights):
            better = sum(1 for o in clips if (table[o] > table[c] if higher else table[o] < table[c]))
            total += w / (k + 1 + better)
        fused[c] = total
    return fused


def test_competition_ranks_by_hand():
    assert competition_ranks([0.1, 0.2, 0.2, 0.5]).tolist() == [1, 2, 2, 4]
    assert competition_ranks([9, 7, 7, 7, 1], higher_is_better=True).tolist() == [1, 2, 2, 2, 5]


def brute_force_feedback(tables, seed_tables, directions, k, seeds, weight, own="", weights=None):
    """The query's fusion plus ``weight`` x the fusion of each of its top ``seeds`` clips' own
    tables (ties by clip id; the query's own clip is no seed); members weighted by ``weights``."""
    first = brute_force(tables, directions, k, weights)
    fused = dict(first)
    for s in [c for c in sorted(first, key=lambda c: (-first[c], c)) if c != own][:seeds]:
        extra = brute_force([t[s] for t in seed_tables], directions, k, weights)
        fused = {c: fused[c] + weight * extra[c] for c in fused}
    return fused


@pytest.mark.parametrize("seed", range(40))
def test_top_k_equals_brute_force_fusion(seed):
    """Random tables with ties, every top and a small first depth, with and without feedback: the
    certain-top loop must give the brute-force fused scores and order."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 60))
    clips = [f"{i:02d}_{j:02d}" for i, j in zip(rng.permutation(99)[:n], rng.integers(1, 20, n))]
    clips = sorted(set(clips))
    n = len(clips)
    levels = int(rng.integers(2, 12))  # few levels: many ties
    TableA.table = {c: float(rng.integers(levels)) / levels for c in clips}
    TableB.table = {c: float(rng.integers(levels)) / levels for c in clips}
    TableC.table = {c: float(rng.random()) for c in clips}
    for table in (TableA, TableB, TableC):
        table.seed_tables = {s: {c: float(rng.integers(levels)) / levels for c in clips} for s in clips}
    k = float(rng.choice([0.0, 1.0, 10.0, 60.0]))
    seeds, weight = int(rng.integers(0, 3)), float(rng.choice([0.5, 1.0, 2.0]))
    weights = [1.0, 1.0, 1.0] if seed % 3 == 0 else [float(w) for w in rng.choice([0.0, 0.5, 1.0, 3.0], 3)]
    if not any(weights):
        weights[0] = 1.0
    fusion = technique("fusion", members="test_table_a,test_table_b,test_table_c", k=k, combine="ranks",
                       feedback=seeds, feedback_weight=weight,
                       weights="" if seed % 3 == 0 else ",".join(f"{w:g}" for w in weights))
    fusion.first_depth = int(rng.integers(1, 6))
    entries = [Entry(c, f"/{c}.amc", {m: {"x": np.zeros(1)} for m in ("test_table_a", "test_table_b", "test_table_c")},
                     np.arange(1, 3), 2) for c in clips]
    prepared = fusion.prepare(entries, motion=lambda entry, start, end, fps: None)
    tables = [TableA.table, TableB.table, TableC.table]
    own = str(rng.choice(clips)) if seed % 2 else ""
    expected = brute_force_feedback(tables, [TableA.seed_tables, TableB.seed_tables, TableC.seed_tables],
                                    [False, True, False], k, seeds, weight, own, weights)
    for top in [1, 2, 5, None]:
        got = fusion.search(Query(None, clip=own), prepared, top=top)
        want = sorted(expected, key=lambda c: -expected[c])[:top]  # ties by clip id
        assert [m.clip for m in got] == want
        assert [m.score for m in got] == pytest.approx([expected[c] for c in want], abs=1e-12)
        for m in got:  # majority of the members' own decisions
            votes = (TableA.table[m.clip] <= 0.5) + (TableB.table[m.clip] >= 0.5) + (TableC.table[m.clip] <= 0.5)
            assert m.match == (votes >= 2)
            assert (m.start, m.end) == (1, 2)  # only test_table_c localises
    # decisions from one member: that member's own, on the same fused ranking
    one = technique("fusion", members="test_table_a,test_table_b,test_table_c", k=k, combine="ranks",
                    feedback=seeds, feedback_weight=weight, decisions="test_table_b",
                    weights=",".join(f"{w:g}" for w in weights))
    one.first_depth = fusion.first_depth
    by_b = one.prepare(entries, motion=lambda entry, start, end, fps: None)
    for top in [1, 5, None]:
        got = one.search(Query(None, clip=own), by_b, top=top)
        assert [m.clip for m in got] == sorted(expected, key=lambda c: -expected[c])[:top]
        assert [m.match for m in got] == [TableB.table[m.clip] >= 0.5 for m in got]


def brute_force_scores(tables, directions, own, weights, depth=50):
    """sum_m w_m (g_m - mean) / sd, g the score (negated for a distance), the mean and the
    population deviation over the ``depth`` best clips other than ``own``, clip by clip."""
    clips = sorted(tables[0])
    fused = dict.fromkeys(clips, 0.0)
    for table, higher, w in zip(tables, directions, weights):
        g = {c: table[c] if higher else -table[c] for c in clips}
        rest = sorted((g[c] for c in clips if c != own), reverse=True)[:depth]
        mu = sum(rest) / len(rest)
        sd = (sum((x - mu) ** 2 for x in rest) / len(rest)) ** 0.5
        for c in clips:
            fused[c] += w * ((g[c] - mu) / sd if sd > 1e-12 * max(1.0, abs(mu)) else 0.0)  # tied: 0
    return fused


@pytest.mark.parametrize("seed", range(30))
def test_score_fusion_equals_brute_force(seed, monkeypatch):
    """combine="scores" on random tables with ties, with and without feedback and the query's
    own clip, statistics over the best few clips, small first depths: the brute-force sum of
    standard scores, in order, for every top."""
    from motion_index.indexers import fusion as fusion_module
    depth = int(np.random.default_rng(seed).choice([3, 8, 50]))
    monkeypatch.setattr(fusion_module, "STAT_DEPTH", depth)
    rng = np.random.default_rng(100 + seed)
    clips = sorted({f"{i:02d}_{j:02d}" for i, j in zip(rng.permutation(99)[:int(rng.integers(3, 60))],
                                                       rng.integers(1, 20, 60))})
    levels = int(rng.integers(2, 12))
    for table in (TableA, TableB, TableC):
        table.table = {c: float(rng.integers(levels)) / levels for c in clips}
        table.seed_tables = {s: {c: float(rng.integers(levels)) / levels for c in clips} for s in clips}
    weights = [float(w) for w in rng.choice([0.0, 0.1, 0.5, 1.0], 3)]
    weights[2] = 1.0
    seeds, weight = int(rng.integers(0, 3)), float(rng.choice([0.5, 1.0]))
    fusion = technique("fusion", members="test_table_a,test_table_b,test_table_c", combine="scores",
                       feedback=seeds, feedback_weight=weight, weights=",".join(f"{w:g}" for w in weights))
    fusion.first_depth = int(rng.integers(1, 6))
    entries = [Entry(c, f"/{c}.amc", {m: {"x": np.zeros(1)} for m in ("test_table_a", "test_table_b", "test_table_c")},
                     np.arange(1, 3), 2) for c in clips]
    prepared = fusion.prepare(entries, motion=lambda entry, start, end, fps: None)
    own = str(rng.choice(clips)) if seed % 2 else ""
    directions = [False, True, False]
    expected = brute_force_scores([TableA.table, TableB.table, TableC.table], directions, own, weights, depth)
    for s in [c for c in sorted(expected, key=lambda c: (-expected[c], c)) if c != own][:seeds]:
        extra = brute_force_scores([t.seed_tables[s] for t in (TableA, TableB, TableC)], directions, own, weights,
                                   depth)
        expected = {c: expected[c] + weight * extra[c] for c in expected}
    for top in [1, 3, None]:
        got = fusion.search(Query(None, clip=own), prepared, top=top)
        want = sorted(expected, key=lambda c: (-expected[c], c))[:top]
        assert [m.score for m in got] == pytest.approx([expected[c] for c in want], abs=1e-9)
        assert [m.clip for m in got] == want or len(set(round(expected[c], 9) for c in want)) < len(want)
        for m in got:  # no member is in DECISION_ORDER: the members' majority decides
            votes = (TableA.table[m.clip] <= 0.5) + (TableB.table[m.clip] >= 0.5) + (TableC.table[m.clip] <= 0.5)
            assert m.match == (votes >= 2)


def test_combine_must_be_ranks_or_scores():
    with pytest.raises(ValueError, match="combine must be ranks or scores"):
        technique("fusion", combine="votes")


def test_the_decisions_are_the_most_reliable_members():
    assert technique("fusion").members[technique("fusion").decider].name == "dtw_3d"
    assert technique("fusion", members="features,dtw_quat").decider == 1       # dtw_quat
    assert technique("fusion", decisions="majority").decider is None
    assert technique("fusion", decisions="features").decider == 2                 # members dtw_3d,pca_svd,features
    with pytest.raises(ValueError, match="decisions must be best, majority or a member"):
        technique("fusion", decisions="ppca")


@pytest.mark.parametrize("weights", ["1,2", "1,x,1", "0,0,0", "-1,1,1", "1,1,1e9", "nan,1,1"])
def test_weights_must_be_one_number_per_member(weights):
    from motion_index.io_amc.errors import ParameterError
    with pytest.raises(ParameterError, match="fusion: weights"):
        technique("fusion", members="test_table_a,test_table_b,test_table_c", weights=weights)


def test_unknown_and_repeated_members():
    with pytest.raises(ValueError, match="cannot fuse nope"):
        technique("fusion", members="features,nope")
    with pytest.raises(ValueError, match="repeat"):
        technique("fusion", members="features,features")
    with pytest.raises(ValueError, match="cannot fuse fusion"):
        technique("fusion", members="features,fusion")
    for bad in ({"feedback": -1}, {"feedback": 1.5}, {"feedback_weight": -1.0}, {"feedback_seconds": 0.0}):
        with pytest.raises(ValueError, match="feedback"):
            technique("fusion", **bad)


def fused_by_hand(index, fusion, q):
    """Brute-force fusion (of standard scores, or of ranks) of the members' complete rankings of
    ``q``, from the library."""
    tables = [{x.clip: x.score for x in index.search(q, m, top=None)} for m in fusion.members]
    directions = [m.higher_is_better for m in fusion.members]
    if fusion.params["combine"] == "scores":
        return brute_force_scores(tables, directions, q.clip, fusion.weights)   # 7 clips: all in the statistics
    return brute_force(tables, directions, fusion.params["k"], fusion.weights)


def test_library_stores_only_the_members(cmu, tmp_path, linked_library):
    """fusion in a library: the cache holds the members' features once; the joined entries
    rank like the members fused by hand; a real walk query finds walks."""
    lib = linked_library(tmp_path / "lib", ["07_09", "07_10", "07_11", "49_08", "60_03", "05_06", "131_03"])
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    fusion = technique("fusion", feedback=0)
    report = index.update([fusion], workers=1)
    assert report.reused == 0 and len(report.computed) == 7
    again = index.update([technique(n) for n in ("features", "dtw_3d", "pca_svd")], workers=1)
    assert not again.computed and again.reused == 3 * 7  # the members' own entries
    entries = index.entries(fusion)
    assert sorted(e.clip for e in entries) == sorted(index.clips())
    q = index.query("07_09:1-200")
    got = index.search(q, fusion, top=None)
    expected = fused_by_hand(index, fusion, q)
    assert [x.score for x in got] == pytest.approx(sorted(expected.values(), reverse=True), abs=1e-12)
    assert {x.clip for x in got[:3]} == {"07_09", "07_10", "07_11"}  # the walks
    assert got[0].start is not None and all(x.path.endswith(x.clip + ".amc") for x in got)
    top2 = index.search(q, fusion, top=2)
    assert [x.clip for x in top2] == [x.clip for x in got[:2]]
    ranks = technique("fusion", feedback=0, combine="ranks")   # the earlier default, by ranks
    got = index.search(q, ranks, top=None)
    expected = fused_by_hand(index, ranks, q)
    assert [x.score for x in got] == pytest.approx(sorted(expected.values(), reverse=True), abs=1e-12)


def test_feedback_adds_the_top_clips_middle(cmu, tmp_path, linked_library):
    """feedback=1: the middle 4 s (120 rows at 30 frames/s, all of a shorter clip) of the best
    clip other than the query's own, read through the library, is searched as a second query that
    leaves out the same clip; its fused scores count feedback_weight times. Decisions and frame
    ranges stay those of the user's query."""
    lib = linked_library(tmp_path / "lib", ["07_09", "07_10", "49_08", "60_03", "05_06", "05_03", "131_03"])
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    plain, fb = technique("fusion", feedback=0), technique("fusion", feedback=1, feedback_weight=0.5)
    entries = index.entries(plain, workers=1)
    long_seeds = 0
    for spec in ("07_09:1-200", "60_03:1-400"):
        q = index.query(spec)
        got = index.search(q, plain, top=None)
        seed = next(x for x in got if x.clip != q.clip)
        fm = next(e.frame_map for e in entries if e.clip == seed.clip)
        rows = min(len(fm), 120)
        long_seeds += rows < len(fm)
        a = (len(fm) - rows) // 2
        end = fm[a + rows] - 1 if a + rows < len(fm) else load_clip(index.clip_path(seed.clip).path).frame_count
        sq = Query(index.query(f"{seed.clip}:{fm[a]}-{end}").data, clip=q.clip)
        first, extra = fused_by_hand(index, plain, q), fused_by_hand(index, plain, sq)
        both = {c: first[c] + 0.5 * extra[c] for c in first}
        got_fb = index.search(q, fb, top=None)
        assert [x.score for x in got_fb] == pytest.approx(sorted(both.values(), reverse=True), abs=1e-12)
        assert [x.clip for x in index.search(q, fb, top=3)] == [x.clip for x in got_fb[:3]]
        own = {y.clip: (y.start, y.end, y.match) for y in got}
        assert [(x.start, x.end, x.match) for x in got_fb] == [own[x.clip] for x in got_fb]
    assert long_seeds  # one seed was cut to its middle


def test_one_member_keeps_its_order():
    """One member: the fused order is the member's order."""
    rng = np.random.default_rng(3)
    clips = [f"{i:02d}_01" for i in range(12)]
    TableC.table = {c: float(rng.random()) for c in clips}
    fusion = technique("fusion", members="test_table_c", k=10.0, feedback=0)
    entries = [Entry(c, "", {"test_table_c": {"x": np.zeros(1)}}, np.arange(1, 3), 2) for c in clips]
    got = [m.clip for m in fusion.search(Query(None), entries, top=None)]
    assert got == sorted(clips, key=lambda c: TableC.table[c])


@pytest.mark.parametrize("feedback", [1, 0])
def test_a_lower_body_query_keeps_the_members_views_across_searches(cmu, tmp_path, linked_library, feedback):
    """A legs-only BVH query: the index prepares (and keeps) every member's view for the joints
    the member searches it on (dtw_3d: the default joints the query has), and, with feedback, the
    views the seeds (whole-body library clips) are searched on. Before, dtw_3d prepared its view
    again for every search it made (feedback=1: 4 times a fusion search, 7 prepares for the first
    search and 4 more for each repeat; 40 s a repeated search on the 95 clips). The ranking is the
    reference's (the members' complete rankings), and, without feedback, the fusion by hand."""
    lib = linked_library(tmp_path / "lib", ["16_15", "35_01", "07_01", "09_06", "07_02"])
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    fusion = technique("fusion", feedback=feedback)
    entries = index.entries(fusion, workers=1)
    query = index.query(str(cmu / "bvh" / "16_15_imusim-legs-only.bvh"))
    calls = []
    for m in fusion.members:
        real = m.prepare
        m.prepare = (lambda real, name: lambda *a, **k: calls.append(name) or real(*a, **k))(real, m.name)
    got = [[(x.clip, x.score, x.match, x.start, x.end) for x in index.search(query, fusion, top=3, entries=entries)]
           for _ in range(3)]
    # one view per member; dtw_3d one more, for the seeds' joints (all of them), with feedback
    assert sorted(calls) == sorted(["dtw_3d", "pca_svd", "features"] + ["dtw_3d"] * feedback), calls
    assert got[0] == got[1] == got[2]
    for m in fusion.members:
        del m.prepare
    reference = technique("fusion", feedback=feedback)
    plain = reference._search_plain(query, reference.prepare(entries, motion=index.motion), 3, None)
    assert got[0] == [(x.clip, x.score, x.match, x.start, x.end) for x in plain]
    if not feedback:
        expected = fused_by_hand(index, fusion, query)
        assert [x[1] for x in got[0]] == pytest.approx(sorted(expected.values(), reverse=True)[:3], abs=1e-12)
    index.close()


def test_a_query_a_member_refuses_is_refused_as_fusions(cmu, tmp_path, linked_library):
    """A query too short for pca_svd's segment models: fusion names itself and the member, and the
    members it suggests do take the query."""
    lib = linked_library(tmp_path / "lib", ["07_09", "07_10", "49_08"])
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    fusion = technique("fusion", feedback=0)
    index.update([fusion], workers=1)
    q = index.query("07_09:1-8")   # 2 rows at 30 frames/s
    with pytest.raises(ParameterError, match=r"^fusion: its member pca_svd: the query has .*"
                                             r"\(members=dtw_3d,features\)$"):
        index.search(q, fusion, top=2)
    suggested = technique("fusion", feedback=0, members="dtw_3d,features")
    assert len(index.search(q, suggested, top=2)) == 2
