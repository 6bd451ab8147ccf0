"""The subject-disjoint fold protocol on a toy library of score tables (no data needed): choices see
only the training subjects, a chosen rule is applied unchanged to the held-out fold, and the
measures agree with brute-force versions."""

import itertools

import numpy as np
import pytest

from motion_index.indexers import technique
from motion_index.indexers.base import Match
from motion_index.indexers.evaluation import folds as F
from motion_index.indexers.evaluation.measures import average_precision, decision_measures
from motion_index.indexers.evaluation.score_table import ScoreTable, Segment, load_table, query_set, save_table

SUBJECTS = ("a", "b", "c", "d")
CLASSES = ("walk", "jump", "kick")


def toy(seed=0, methods=("m1", "m2", "m3"), noise=(0.6, 1.0, 1.5), bias=0.5, multi=True):
    """12 clips (3 per subject, one per class; with ``multi`` two subjects' kicks also walk),
    whole-clip queries, tables whose goodness is class agreement plus noise plus a same-subject
    bonus ``bias`` (the bias cross-subject AP is there to measure)."""
    rng = np.random.default_rng(seed)
    clips, classes_of, subject_of = [], {}, {}
    for s in SUBJECTS:
        for i, c in enumerate(CLASSES):
            name = f"{s}_{i}"
            clips.append(name)
            classes_of[name] = (c,) if i < 2 or s in "ab" or not multi else (c, "walk")
            subject_of[name] = s
    segs = [Segment(c, c, 1, 100) for c in clips]
    tables, seeds = {}, {}
    for m, sd in zip(methods, noise):
        same_class = np.array([[bool(set(classes_of[a]) & set(classes_of[b])) for b in clips] for a in clips], float)
        same_subj = np.array([[subject_of[a] == subject_of[b] for b in clips] for a in clips], float)
        g = same_class + bias * same_subj + sd * rng.standard_normal((len(clips), len(clips)))
        match = g > 1.0
        tables[m] = ScoreTable(m, clips, segs, g, match)
        seeds[m] = ScoreTable(m, clips, [Segment(c + "~mid", c, 1, 50) for c in clips],
                              g + 0.3 * rng.standard_normal(g.shape), match)
    return F.Labelled(tables, classes_of, subject_of, seeds)


def test_choosers_never_see_the_held_out_subjects():
    data = {"clips": toy()}
    seen = []

    def recording(train):
        v = train["clips"]
        seen.append(set(v.clips) | {s.clip for s in v.segments} | set(v.classes_of) | set(v.subject_of)
                    | {c for t in v.seeds.values() for c in t.clips}
                    | {c for t in v.tables.values() for c in t.clips})
        for t in v.tables.values():  # the arrays themselves are cut to the training clips
            assert t.good.shape == (len(v.segments), len(v.clips))
        return F.rule_only(F.Single("m1"))(train)

    folds = F.subject_folds(SUBJECTS)
    res = F.cross_validate(data, folds, recording)
    assert len(seen) == len(folds) == 4
    for held, got in zip(folds, seen):
        assert got and not any(c.split("_")[0] in held for c in got)
    # every query is held out exactly once
    d = data["clips"]
    got = sorted((u[1], u[2]) for h in res for u in h.units)
    assert got == sorted((d.segments[r].qid, c) for r, c in d.units())


def test_a_leaking_view_is_refused(monkeypatch):
    data = {"clips": toy()}
    monkeypatch.setattr(F.Labelled, "train_view", lambda self, held: self)  # a broken view that shows all
    with pytest.raises(AssertionError, match="held-out"):
        F.cross_validate(data, F.subject_folds(SUBJECTS), F.rule_only(F.Single("m1")))


def test_the_rule_chosen_on_one_fold_is_applied_unchanged():
    data = {"clips": toy(1)}
    folds = F.subject_folds(SUBJECTS, 2)
    chosen = []

    def choose(train):
        got = F.rule_only(F.Single("m2"))(train)
        chosen.append(got)
        return got

    res = F.cross_validate(data, folds, choose)
    for (method, rule), held, h in zip(chosen, folds, res):
        assert h.rule is rule and h.method is method
        # the same rule, by hand on the held-out queries over every clip
        d = data["clips"]
        rows = [i for i, s in enumerate(d.segments) if d.subject_of[s.clip] in held]
        tp = fp = fn = tn = 0
        for i in rows:
            s = d.segments[i]
            others = [j for j, c in enumerate(d.clips) if c != s.clip]
            g = d.tables["m2"].good[i, others]
            decide = _by_hand(rule, g)
            for c in d.classes_of[s.clip]:
                if not any(c in d.classes_of[d.clips[j]] for j in others):
                    continue
                rel = np.array([c in d.classes_of[d.clips[j]] for j in others])
                m = decision_measures(decide, rel)
                tp, fp, fn, tn = tp + m["tp"], fp + m["fp"], fn + m["fn"], tn + m["tn"]
        assert h.counts["clips"] == (tp, fp, fn, tn)
    # a rule chosen on fold 0's training subjects gives other decisions on fold 1 than a rule
    # chosen there (the test is not vacuous) only if the two differ; both are recorded
    assert all(isinstance(r, F.Rule) for _, r in chosen)


def _by_hand(rule, g):
    if rule.kind == "rank":
        order = np.argsort(-g)
        out = np.zeros(len(g), bool)
        out[order[: int(rule.t)]] = True
        return out
    if rule.kind == "relative":
        med, top = np.median(g), np.max(g)
        return (g - med) / (top - med) >= rule.t
    if rule.kind == "z":
        return (g - g.mean()) / g.std() >= rule.t
    raise AssertionError(rule.kind)


@pytest.mark.parametrize("rule", [F.Rule("rank", 3), F.Rule("relative", 0.5), F.Rule("z", 1.0)])
def test_rules_by_hand(rule):
    rng = np.random.default_rng(3)
    g = rng.standard_normal((5, 9))
    keep = np.ones_like(g, bool)
    got = rule.decide(g, np.zeros_like(keep), keep)
    for i in range(5):
        assert (got[i] == _by_hand(rule, g[i])).all()


def test_ap_and_cross_subject_ap_against_brute_force():
    d = toy(2)
    good = d.good("m3")
    for cross in (False, True):
        keep, rel, rows = d.masks(cross)
        exact = F.exact_ap(good[rows], keep, rel)
        fast = F.fast_ap(good[rows], keep, rel)
        for u, (r, c) in enumerate(d.units()):
            s = d.segments[r]
            ranked = [j for j in np.argsort(-good[r]) if d.clips[j] != s.clip
                      and (not cross or d.subject_of[d.clips[j]] != d.subject_of[s.clip])]
            relevant = [c in d.classes_of[d.clips[j]] for j in ranked]
            want = average_precision(relevant)
            assert (exact[u] is None) == (want is None)
            if want is not None:
                assert exact[u] == pytest.approx(want) and fast[u] == pytest.approx(want)


def test_class_ap_is_the_mean_of_each_class_units_brute_force_ap():
    """bench/generalisation.py --classes: per class, the mean over its units of the AP of the
    query's ranking (own clip left out), and how many subjects have the class."""
    from motion_index.indexers.evaluation.heldout import class_ap
    d = toy(3)
    got = class_ap(d, ["m1", "m3"])
    want = {}
    for r, c in d.units():
        s = d.segments[r]
        for m in ("m1", "m3"):
            good = d.good(m)[r]
            ranked = [j for j in np.argsort(-good, kind="stable") if d.clips[j] != s.clip]
            want.setdefault(c, {}).setdefault(m, []).append(average_precision([c in d.classes_of[d.clips[j]] for j in ranked]))
    assert sorted(got) == sorted(want) == sorted(CLASSES)
    for c in CLASSES:
        n, subjects, ap = got[c]
        assert n == len(want[c]["m1"]) == sum(1 for _, k in d.units() if k == c)
        assert subjects == len({d.subject_of[x] for x in d.clips if c in d.classes_of[x]})
        for m in ("m1", "m3"):
            assert ap[m] == pytest.approx(np.mean(want[c][m]))
    # walk: 4 walks and the two kicks that also walk (subjects c and d), held by all 4 subjects
    assert got["walk"][:2] == (6, 4) and got["kick"][:2] == (4, 4)


def test_cross_subject_ap_removes_the_same_subject_bias():
    # a ranking that puts the query subject's clips first: plain AP rewards it, cross AP does not
    d = toy(4, methods=("m1",), noise=(0.0,), bias=1.5, multi=False)
    keep, rel, rows = d.masks(False)
    xkeep, xrel, _ = d.masks(True)
    good = d.good("m1")[rows]
    ap, xap = F.exact_ap(good, keep, rel), F.exact_ap(good, xkeep, xrel)
    assert all(x == pytest.approx(1.0) for x in xap if x is not None)
    assert min(a for a in ap if a is not None) < 1.0


def check_matrix_fusion(d, decisions):
    """Fusion.apply's scores and decisions against technique("fusion")._fuse, per query row."""
    fused, own = F.Fusion(("features", "dtw_quat", "dtw_3d"), (1.0, 1.0, 1.0), 10.0, 0, decisions=decisions).apply(d)
    shipped = technique("fusion", members="features,dtw_quat,dtw_3d", combine="ranks", feedback=0, decisions=decisions)
    for r in range(len(d.segments)):
        lists = []
        for m in shipped.members:
            g = d.good(m.name)[r]
            order = np.argsort(-g, kind="stable")
            sign = 1.0 if m.higher_is_better else -1.0
            lists.append([Match(d.clips[j], sign * g[j], bool(d.own_match(m.name)[r, j])) for j in order])
        got = shipped._fuse([lists], [1.0], len(d.clips), len(d.clips), None)
        by_clip = {x.clip: x for x in got}
        for j, c in enumerate(d.clips):
            assert by_clip[c].score == pytest.approx(fused[r, j])
            assert by_clip[c].match == own[r, j]


def test_matrix_fusion_equals_the_shipped_fusion():
    """Fusion.apply without feedback ranks exactly as technique("fusion", feedback=0)._fuse of
    the members' complete rankings; with feedback, as a by-hand loop."""
    d = toy(5, methods=("features", "dtw_quat", "dtw_3d"))
    for decisions in ("best", "majority"):
        check_matrix_fusion(d, decisions)
    assert (F.Fusion(("features", "dtw_quat", "dtw_3d"), (1.0, 1.0, 1.0)).apply(d)[1] == d.own_match("dtw_3d")).all()
    fb, _ = F.Fusion(("features", "dtw_quat", "dtw_3d"), (1.0, 2.0, 0.5), 10.0, 1, 0.7).apply(d)
    for r, s in enumerate(d.segments):
        def rrf(goods, weights):
            out = np.zeros(len(d.clips))
            for g, w in zip(goods, weights):
                for j in range(len(g)):
                    out[j] += w / (10.0 + 1 + np.sum(g > g[j]))
            return out
        names = ("features", "dtw_quat", "dtw_3d")
        first = rrf([d.good(m)[r] for m in names], (1.0, 2.0, 0.5))
        cands = [j for j in range(len(d.clips)) if d.clips[j] != s.clip]
        seed = max(cands, key=lambda j: (first[j], -j))
        second = rrf([d.seed_good(m)[seed] for m in names], (1.0, 2.0, 0.5))
        assert np.allclose(fb[r], first + 0.7 * second)


@pytest.mark.parametrize("depth", [5, 50])
def test_score_fusion_equals_the_shipped_fusion(depth, monkeypatch):
    """ScoreFusion.apply ranks and scores as technique("fusion", combine="scores")._fuse_scores
    of the members' complete rankings (own clip out of the statistics, which are over the best
    ``depth`` clips; one clip left unranked), and its feedback as a by-hand loop of mean and
    deviation."""
    from motion_index.indexers import fusion as fusion_module
    monkeypatch.setattr(fusion_module, "STAT_DEPTH", depth)
    d = toy(7, methods=("features", "dtw_quat", "dtw_3d"))
    d.tables["dtw_quat"].good[:, 3] = np.nan   # a clip dtw_quat does not rank: it gets its worst
    names, weights = ("features", "dtw_quat", "dtw_3d"), (0.25, 0.5, 1.0)
    fused, own = F.ScoreFusion(names, weights, decisions="best").apply(d)
    shipped = technique("fusion", members="features,dtw_quat,dtw_3d", feedback=0, weights="0.25,0.5,1")
    for r, seg in enumerate(d.segments):
        lists = []
        for m in shipped.members:
            g = d.good(m.name)[r]
            order = [j for j in np.argsort(-g, kind="stable") if np.isfinite(g[j])]
            sign = 1.0 if m.higher_is_better else -1.0
            lists.append([Match(d.clips[j], sign * g[j], bool(d.own_match(m.name)[r, j])) for j in order])
        got = {x.clip: x for x in shipped._fuse_scores([lists], [1.0], seg.clip, len(d.clips), len(d.clips), None)}
        for j, c in enumerate(d.clips):
            assert got[c].score == pytest.approx(fused[r, j])
            assert got[c].match == own[r, j] == d.own_match("dtw_3d")[r, j]

    def by_hand(g, own_clip):
        rest = sorted((x for c, x in zip(d.clips, g) if c != own_clip and np.isfinite(x)), reverse=True)[:depth]
        mu = sum(rest) / len(rest)
        sd = (sum((x - mu) ** 2 for x in rest) / len(rest)) ** 0.5
        worst = min(x for x in g if np.isfinite(x))
        return np.array([(x if np.isfinite(x) else worst) - mu for x in g]) / sd

    fb, _ = F.ScoreFusion(names, weights, feedback=1, feedback_weight=0.7).apply(d)
    for r, s in enumerate(d.segments):
        first = sum(w * by_hand(d.good(m)[r], s.clip) for m, w in zip(names, weights))
        seed = max((j for j in range(len(d.clips)) if d.clips[j] != s.clip), key=lambda j: (first[j], -j))
        second = sum(w * by_hand(d.seed_good(m)[seed], s.clip) for m, w in zip(names, weights))
        assert np.allclose(fb[r], first + 0.7 * second)


def test_fusion_chosen_on_folds_sees_only_training_data():
    data = {"clips": toy(6)}
    grid = F.fusion_grid(["m1", "m2", "m3"], ks=(10.0,), feedback=(0, 1))
    assert len(grid) == len({g.label() for g in grid})
    res = F.cross_validate(data, F.subject_folds(SUBJECTS), F.method_and_rule(grid))
    assert all(h.method in grid for h in res)
    s = F.summarise_folds(res)
    assert 0 <= s["map"] <= 1 and 0 <= s["xmap"] <= 1


def test_subject_folds():
    assert F.subject_folds(["b", "a", "c"]) == [frozenset("a"), frozenset("b"), frozenset("c")]
    got = F.subject_folds(list("abcdefg"), 3)
    assert sorted(itertools.chain(*got)) == list("abcdefg") and len(got) == 3
    with pytest.raises(ValueError):
        F.subject_folds(list("abc"), 1)


def test_query_sets_and_table_files(tmp_path):
    frames = {"x_1": (600, 120.0), "x_2": (100, 120.0)}
    w1 = query_set("windows", frames)
    assert w1 == query_set("windows", frames)  # fixed seed
    for s in w1:
        n = frames[s.clip][0]
        assert 1 <= s.start <= s.end <= n
        assert s.end - s.start + 1 == n or 240 <= s.end - s.start + 1 <= 720
    mid = query_set("seeds", frames)
    assert (mid[0].start, mid[0].end) == (61, 540) and (mid[1].start, mid[1].end) == (1, 100)
    d = toy()
    t = d.tables["m1"]
    save_table(tmp_path / "t.npz", t)
    back = load_table(tmp_path / "t.npz")
    assert back.clips == t.clips and back.segments == t.segments
    assert np.array_equal(back.good, t.good) and np.array_equal(back.match, t.match)


def with_spreads(d, seed=4):
    """The toy's tables as negated costs, and a spread per query (the dtw_3d shape)."""
    rng = np.random.default_rng(seed)
    spreads = rng.uniform(0.005, 0.5, len(d.segments))
    tables = {n: ScoreTable(n, t.clips, t.segments, -np.exp(-t.good), t.match) for n, t in d.tables.items()}
    return F.Labelled(tables, d.classes_of, d.subject_of, {}, spreads={"m1": spreads})


def test_the_spread_scaled_rule_by_hand_and_chosen_on_training_subjects_only():
    d = with_spreads(toy(2))
    seen = []

    def choose(train):
        v = train["clips"]
        # the view's spreads are the training queries' own, in the view's order
        want = [d.spreads["m1"][[s.qid for s in d.segments].index(s.qid)] for s in v.segments]
        assert list(v.spread("m1")) == want
        got = F.scaled_rule("m1")(train)
        seen.append(got)
        return got

    folds = F.subject_folds(SUBJECTS, 2)
    res = F.cross_validate({"clips": d}, folds, choose)
    for (method, rule), held, h in zip(seen, folds, res):
        assert isinstance(method, F.Scaled) and method.power in F.SPREAD_POWERS and rule.kind == "absolute"
        tp = fp = fn = 0
        for i, s in enumerate(d.segments):
            if d.subject_of[s.clip] not in held:
                continue
            factor = (max(d.spreads["m1"][i], 0.01) / 0.15) ** method.power
            for c in d.classes_of[s.clip]:
                for j, o in enumerate(d.clips):
                    if o == s.clip or not any(c in d.classes_of[x] for x in d.clips if x != s.clip):
                        continue
                    hit = -d.tables["m1"].good[i, j] <= -rule.t * factor   # cost <= t x factor
                    rel = c in d.classes_of[o]
                    tp, fp, fn = tp + (hit and rel), fp + (hit and not rel), fn + (rel and not hit)
        assert h.counts["clips"][:3] == (tp, fp, fn)
    # scaling each query's costs by one factor leaves its ranking, so AP, unchanged
    plain = F.cross_validate({"clips": d}, folds, F.fixed(F.Single("m1"), F.Rule("own")))
    flat = lambda r: np.array([np.nan if x is None else x for h in r for u in h.units for x in u[3:]], float)
    np.testing.assert_allclose(flat(res), flat(plain), rtol=1e-12)


def test_power_zero_is_the_absolute_rule():
    d = with_spreads(toy(3))
    views = [d]
    m, rule = F.choose_scaled_rule(views, "m1", powers=(0.0,))
    assert F.choose_rule(views, F.Single("m1"), ("absolute",)) == rule
    assert (m.apply(d)[0] == d.good("m1")).all()
    with pytest.raises(Exception, match="spreads"):
        F.Scaled("m2", 0.5).apply(d)


def test_a_cached_table_is_computed_again_for_other_code(tmp_path, monkeypatch):
    from motion_index.indexers.evaluation import score_table as ST
    t = toy().tables["m1"]
    calls = []
    entries = [type("E", (), {"clip": c})() for c in t.clips]

    def compute():
        calls.append(1)
        return t

    args = (str(tmp_path), "m1", {"p": 1}, entries, t.segments, compute)
    assert len(ST.code_digest()) == 16 and ST.code_digest() == ST.code_digest()
    ST.cached_table(*args)
    back = ST.cached_table(*args)
    assert len(calls) == 1 and np.array_equal(back.good, t.good)     # read back, not computed
    monkeypatch.setattr(ST, "_CODE_DIGEST", "another version")
    ST.cached_table(*args)
    assert len(calls) == 2 and len(list(tmp_path.iterdir())) == 2


def test_the_code_digest_ignores_docstrings_and_comments_but_not_code():
    from motion_index.indexers.evaluation.score_table import _code_of
    a = b'"""Module."""\n\ndef f(x):\n    """What f does."""\n    return x + 1  # one more\n'
    b = b'"""Another text."""\n\ndef f(x):\n    """Said otherwise."""\n    # a comment\n    return x + 1\n'
    assert _code_of(a) == _code_of(b)
    assert _code_of(a) != _code_of(a.replace(b"x + 1", b"x + 2"))
    assert _code_of(b'def g():\n    """Only a docstring."""\n') != _code_of(b'def g():\n    return 1\n')
    assert _code_of(b"def (:") == b"def (:"         # not Python: its bytes count
