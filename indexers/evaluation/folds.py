"""Subject-disjoint cross-validation of rankings, fusion and match decisions over score tables.

Everything chosen by looking at labels (a match rule's threshold, fusion weights, which technique
or parameter variant) is chosen by a *chooser* that sees only the training subjects' queries and
clips (:meth:`Labelled.train_view`), and is then applied unchanged to the held-out subjects'
queries ranked over the whole library (:meth:`Labelled.test_view`). Every query is held out
exactly once; the figures reported are those of the held-out queries only.

Measures per evaluation unit (a query row and one of its classes):

* ``ap``: tie-aware AP over the library without the query's own clip (as ``evaluate``);
* ``xap``: cross-subject AP: the query subject's clips are removed from the ranking and the
  relevant clips are those of the class from other subjects (None when there are none);
* match decisions pooled over units (own clip left out): the thesis's FP/FN ratios and F1.

Rankings (``method``) and decisions (``rule``) are small objects with an ``apply(view)`` so that
what was chosen on one fold is the same object applied to another.
"""

from dataclasses import dataclass, field

import numpy as np

from .measures import measures_from_counts, tie_aware_average_precision
from ..dtw.dtw_3d import SPREAD_FLOOR, SPREAD_REFERENCE
from ..fusion import standard_rows
from ...io_amc.errors import ParameterError


# ---------------------------------------------------------------------------------------------
# labelled score tables and their fold views

class Labelled:
    """Score tables of one query set (``tables`` {method name: ScoreTable}, same segments and
    clips), the seed tables for fusion feedback (``seeds``: every clip's middle as a query, same
    clips), clip labels ``classes_of`` and ``subject_of``. A view (:meth:`train_view`,
    :meth:`test_view`) is a new object holding copies of only what it may see."""

    def __init__(self, tables, classes_of, subject_of, seeds=None, unit_classes=None, spreads=None):
        self.tables = tables
        self.spreads = spreads or {}  # {method name: (queries,) the query's pose spread}
        first = next(iter(tables.values()))
        self.clips = list(first.clips)
        self.segments = list(first.segments)
        for t in tables.values():
            if list(t.clips) != self.clips or [s.qid for s in t.segments] != [s.qid for s in self.segments]:
                raise ParameterError(f"score table {t.technique} has other clips or queries than {first.technique}")
        self.seeds = seeds or {}
        self.classes_of = classes_of
        self.subject_of = subject_of
        self.unit_classes = unit_classes  # {qid: classes} for tsv rows (else the clip's classes)
        self._cache = {}

    def subjects(self):
        return sorted({self.subject_of[s.clip] for s in self.segments} | {self.subject_of[c] for c in self.clips})

    def good(self, name):
        """(queries, clips) goodness of method table ``name``."""
        return self.tables[name].good

    def spread(self, name):
        """(queries,) what method ``name``'s match threshold scales by (:class:`Scaled`)."""
        if name not in self.spreads:
            raise ParameterError(f"no query spreads for {name}: only dtw_3d's forward cost has them")
        return self.spreads[name]

    def own_match(self, name):
        return self.tables[name].match

    def seed_good(self, name):
        """(clips, clips): the seed (middle) query of every clip over the clips."""
        t = self.seeds[name]
        at = {c: i for i, c in enumerate(t.clips)}
        idx = [at[c] for c in self.clips]
        return t.good[np.ix_(idx, idx)]

    def ranks(self, name, seeds=False):
        """Competition ranks of table ``name`` (or of its seed table), computed once per view."""
        key = ("ranks", name, seeds)
        if key not in self._cache:
            self._cache[key] = competition_ranks(self.seed_good(name) if seeds else self.good(name))
        return self._cache[key]

    def units(self):
        """(row, class) pairs: every class of the query that another clip of the view has."""
        key = "units"
        if key not in self._cache:
            out = []
            for r, s in enumerate(self.segments):
                classes = (self.unit_classes or {}).get(s.qid) or self.classes_of.get(s.clip, ())
                for c in sorted(classes):
                    if any(c in self.classes_of.get(o, ()) for o in self.clips if o != s.clip):
                        out.append((r, c))
            self._cache[key] = out
        return self._cache[key]

    def view(self, rows, cols):
        """A new Labelled of query rows ``rows`` and clip columns ``cols`` (copies); seed tables
        and labels keep only the clips shown (and the queries' own clips)."""
        from .score_table import ScoreTable
        rows, cols = np.asarray(rows, int), np.asarray(cols, int)
        clips = [self.clips[j] for j in cols]
        segs = [self.segments[i] for i in rows]

        def cut(t, r, c):
            return ScoreTable(t.technique, [t.clips[j] for j in c], [t.segments[i] for i in r],
                              t.good[np.ix_(r, c)].copy(), t.match[np.ix_(r, c)].copy(), t.seconds)
        tables = {n: cut(t, rows, cols) for n, t in self.tables.items()}
        seeds = {}
        for n, t in self.seeds.items():
            at = {c: i for i, c in enumerate(t.clips)}
            idx = np.array([at[c] for c in clips], int)
            seeds[n] = cut(t, idx, idx)
        shown = set(clips) | {s.clip for s in segs}
        qids = {s.qid for s in segs}
        return Labelled(tables, {c: v for c, v in self.classes_of.items() if c in shown},
                        {c: v for c, v in self.subject_of.items() if c in shown}, seeds,
                        None if self.unit_classes is None else
                        {q: v for q, v in self.unit_classes.items() if q in qids},
                        {n: np.asarray(v)[rows].copy() for n, v in self.spreads.items()})

    def train_view(self, held):
        """Queries and clips of the subjects not in ``held`` only."""
        rows = [i for i, s in enumerate(self.segments) if self.subject_of[s.clip] not in held]
        cols = [j for j, c in enumerate(self.clips) if self.subject_of[c] not in held]
        return self.view(rows, cols)

    def test_view(self, held):
        """Queries of the subjects in ``held``, ranked over every clip."""
        rows = [i for i, s in enumerate(self.segments) if self.subject_of[s.clip] in held]
        return self.view(rows, range(len(self.clips)))

    # masks ------------------------------------------------------------------------------------
    def masks(self, cross=False):
        """(units, clips) ``keep`` (clips in the ranking) and ``relevant`` arrays, and unit rows."""
        key = ("masks", cross)
        if key not in self._cache:
            units = self.units()
            subj = np.array([self.subject_of[c] for c in self.clips])
            names = np.array(self.clips)
            keep = np.ones((len(units), len(self.clips)), bool)
            rel = np.zeros((len(units), len(self.clips)), bool)
            for u, (r, c) in enumerate(units):
                s = self.segments[r]
                keep[u] = (subj != self.subject_of[s.clip]) if cross else (names != s.clip)
                rel[u] = [c in self.classes_of.get(o, ()) for o in self.clips]
            rel &= keep
            self._cache[key] = (keep, rel, np.array([r for r, _ in units], int))
        return self._cache[key]


def subject_folds(subjects, k=None):
    """Subject-disjoint folds: leave one subject out (``k`` None or >= the number of subjects),
    else ``k`` folds dealt round-robin from the sorted subjects (no data is looked at)."""
    subjects = sorted(subjects)
    if k is None or k >= len(subjects):
        return [frozenset([s]) for s in subjects]
    if k < 2:
        raise ParameterError(f"folds must be at least 2, not {k}")
    return [frozenset(subjects[i::k]) for i in range(k)]


# ---------------------------------------------------------------------------------------------
# measures

def fast_ap(good, keep, rel):
    """AP per unit from (units, cols) arrays, vectorised (ties in column order; for choosing).
    None-free: units without a relevant clip give nan."""
    g = np.where(keep, good, -np.inf)
    order = _row_lexsort(g, keep)
    r = np.take_along_axis(rel, order, axis=1)
    hits = np.cumsum(r, axis=1)
    ranks = np.arange(1, r.shape[1] + 1)
    total = r.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (r * hits / ranks).sum(axis=1) / total, np.nan)


def _row_lexsort(g, keep):
    # best first; kept clips before dropped ones of equal goodness (dropped ones are -inf)
    key = np.where(keep, -g, np.inf)
    return np.argsort(key, axis=1, kind="stable")


def exact_ap(good, keep, rel):
    """Tie-aware AP per unit (``measures.tie_aware_average_precision``), None without relevant."""
    out = []
    for g, k, r in zip(good, keep, rel):
        g, r = g[k], r[k]
        o = np.argsort(-g, kind="stable")
        out.append(tie_aware_average_precision(g[o], r[o]))
    return out


def decision_counts(decide, keep, rel):
    d = decide & keep
    return (int((d & rel).sum()), int((d & ~rel & keep).sum()), int((~d & rel).sum()),
            int((~d & ~rel & keep).sum()))


# ---------------------------------------------------------------------------------------------
# rankings

@dataclass(frozen=True)
class Single:
    """The ranking of one score table, and its own match decisions."""

    name: str

    def apply(self, view):
        return view.good(self.name), view.own_match(self.name)

    def label(self):
        return self.name


def competition_ranks(good):
    """1 + the number of strictly better clips, per row; unranked (-inf) clips get inf."""
    ranks = 1.0 + (good[:, None, :] > good[:, :, None]).sum(axis=2)
    return np.where(np.isfinite(good), ranks, np.inf)


@dataclass(frozen=True)
class Scaled:
    """Method ``name``'s ranking (a negated cost) divided per query by
    (max(spread, floor) / reference) ** ``power``: an ``absolute`` rule on it is dtw_3d's
    spread-scaled threshold (``match_scale``). Rankings, and so AP, are those of ``name``."""

    name: str
    power: float
    reference: float = SPREAD_REFERENCE
    floor: float = SPREAD_FLOOR

    def apply(self, view):
        s = np.maximum(np.asarray(view.spread(self.name), np.float64), self.floor) / self.reference
        return view.good(self.name) / (s ** self.power)[:, None], view.own_match(self.name)

    def label(self):
        return f"{self.name} threshold x (spread/{self.reference:g})^{self.power:g}"


@dataclass(frozen=True)
class Fusion:
    """Weighted reciprocal rank fusion sum_m w_m / (k + rank_m), optionally with the shipped
    technique's pseudo-relevance feedback (the best other clip's middle searched too, its fused
    ranks added with ``feedback_weight``). Decisions as the shipped fusion's ``decisions``:
    ``"best"`` the first member (weight > 0) in its ``DECISION_ORDER``, ``"majority"`` the members'
    majority (weights > 0), or a member's name."""

    members: tuple
    weights: tuple
    k: float = 10.0
    feedback: int = 0
    feedback_weight: float = 1.0
    decisions: str = "best"

    def decider(self):
        """The member whose decisions are the fusion's, or None for the majority."""
        from ..fusion import decision_member
        return decision_member([m for m, w in zip(self.members, self.weights) if w], self.decisions)

    def _fused(self, ranks):
        out = 0.0
        for w, r in zip(self.weights, ranks):
            if w:
                out = out + w / (self.k + r)
        return out

    def apply(self, view):
        fused = self._fused([view.ranks(m) for m in self.members])
        if self.feedback and len(view.segments) and len(view.clips):   # a view without either has no seed
            clips = view.clips
            own = np.array([[c == s.clip for c in clips] for s in view.segments])
            first = np.where(own, -np.inf, fused)
            seed = np.argmax(first, axis=1)  # the first best in clip order: the library's order
            seed_fused = self._fused([view.ranks(m, seeds=True) for m in self.members])
            fused = fused + self.feedback_weight * seed_fused[seed]
        return self._decide(view, fused)

    def _decide(self, view, fused):
        decider = self.decider()
        if decider is not None:
            return fused, view.own_match(decider)
        votes = sum(view.own_match(m).astype(int) for m, w in zip(self.members, self.weights) if w)
        voters = sum(1 for w in self.weights if w)
        return fused, 2 * votes > voters

    def label(self):
        w = ",".join(f"{m}:{x:g}" for m, x in zip(self.members, self.weights) if x)
        return f"fusion[{w} k={self.k:g}{' fb' if self.feedback else ''}]"


@dataclass(frozen=True)
class ScoreFusion(Fusion):
    """The shipped fusion's ``combine="scores"``: the weighted sum of the members' standard
    scores per query (:func:`..fusion.standard_rows`), the feedback seed's added with
    ``feedback_weight``; decisions as :class:`Fusion`'s."""

    def _standard(self, view, own, seeds=None):
        out = 0.0
        for m, w in zip(self.members, self.weights):
            if w:
                g = view.good(m) if seeds is None else view.seed_good(m)[seeds]
                out = out + w * standard_rows(g, own)
        return out

    def apply(self, view):
        clips = view.clips
        own = np.array([[c == s.clip for c in clips] for s in view.segments], bool).reshape(len(view.segments), len(clips))
        fused = self._standard(view, own)
        if self.feedback and len(view.segments) and len(clips):
            seed = np.argmax(np.where(own, -np.inf, fused), axis=1)  # ties: the library's order
            fused = fused + self.feedback_weight * self._standard(view, own, seeds=seed)
        return self._decide(view, fused)

    def label(self):
        w = ",".join(f"{m}:{x:g}" for m, x in zip(self.members, self.weights) if x)
        return f"fusion scores[{w}{' fb' if self.feedback else ''}]"


# ---------------------------------------------------------------------------------------------
# match rules on per-query normalised scores



@dataclass(frozen=True)
class Rule:
    """One global match rule. ``own``: the technique's own decisions; ``absolute``: goodness at
    least ``t`` (a global threshold on the technique's score, like ``own`` but chosen on the
    training folds); ``rank``: the best ``t``
    clips of each query's ranking; ``relative``: clips at least ``t`` of the way from the query's
    median score to its best score; ``z``: clips ``t`` standard deviations above the query's mean
    score. The statistics are over the clips ranked for that query (own clip left out)."""

    kind: str
    t: float = 0.0

    def decide(self, good, own, keep):
        if self.kind == "own":
            return own & keep
        return normalised(self.kind, good, keep) >= _cut(self.kind, self.t)

    def label(self):
        if self.kind == "own":
            return "own threshold"
        return f"top {self.t:g}" if self.kind == "rank" else f"{self.kind} >= {self.t:.4g}"


def normalised(kind, good, keep):
    """The per-query score a rule of ``kind`` thresholds (higher is better; -inf for clips left
    out or not ranked): goodness, minus the rank (so ``>= -t`` keeps the best t), the relative
    position between median and best, or the z score."""
    ok = keep & np.isfinite(good)
    if kind == "absolute":
        return np.where(ok, good, -np.inf)
    g = np.where(ok, good, np.nan)
    if kind == "rank":
        gi = np.where(ok, good, -np.inf)
        better = (gi[:, None, :] > gi[:, :, None]).sum(axis=2)
        return np.where(ok, -(better + 1.0), -np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        if kind == "relative":
            med, top = np.nanmedian(g, axis=1, keepdims=True), np.nanmax(g, axis=1, keepdims=True)
            u = (g - med) / np.where(top > med, top - med, 1.0)
        elif kind == "z":
            u = (g - np.nanmean(g, axis=1, keepdims=True)) / np.maximum(np.nanstd(g, axis=1, keepdims=True), 1e-12)
        else:
            raise ParameterError(f"unknown rule kind {kind!r}")
    return np.where(ok, np.nan_to_num(u, nan=-np.inf), -np.inf)


def _cut(kind, t):
    """The value of :func:`normalised` a rule's ``t`` stands for (``rank``: the best t clips)."""
    return -t if kind == "rank" else t


RULE_GRID = {"rank": tuple(float(r) for r in range(1, 21)), "relative": tuple(np.round(np.arange(0.05, 1.0001, 0.05), 3)),
             "z": tuple(np.round(np.arange(0.5, 4.001, 0.25), 3))}


def f1_of(counts):
    tp, fp, fn, _ = counts
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 0.0


# ---------------------------------------------------------------------------------------------
# choosers: they see a training view only

DEFAULT_KINDS = ("absolute", "rank", "relative", "z")


def absolute_grid(goods, n=200):
    """Thresholds for ``absolute``: quantiles of the training goodness (it has the technique's
    own units, so no fixed grid fits every technique)."""
    g = np.concatenate([x[np.isfinite(x)] for x in goods])
    return tuple(np.unique(np.quantile(g, np.linspace(0.0, 1.0, n)))) if len(g) else (0.0,)


def _prepared(views, method):
    out = []
    for v in views:
        good, own = method.apply(v)
        keep, rel, rows = v.masks()
        out.append((v, good[rows], keep, rel, rows))
    return out


def _best_threshold(prepared, kind, subjects=None):
    """(F1, t): the threshold of ``kind`` with the best pooled F1 over ``prepared`` units whose
    query subject is in ``subjects`` (all when None)."""
    parts = []
    for v, good, keep, rel, rows in prepared:
        u = normalised(kind, good, keep)
        if subjects is not None:
            take = np.array([v.subject_of[v.segments[r].clip] in subjects for r in rows], bool)
            u, keep, rel = u[take], keep[take], rel[take]
        parts.append((u, keep, rel))
    grid = absolute_grid([p[0] for p in parts]) if kind == "absolute" else RULE_GRID[kind]
    best = (-1.0, grid[0])
    for t in grid:
        counts = np.sum([decision_counts(u >= _cut(kind, t), k, r) for u, k, r in parts], axis=0)
        f = f1_of(counts)
        if f > best[0] + 1e-12:
            best = (f, float(t))
    return best


def choose_rule(views, method, kinds=DEFAULT_KINDS, inner=5):
    """The match rule for ``method`` from the training ``views`` (one per query set): its kind by
    an inner subject-fold cross-validation of the pooled F1 (thresholds chosen on the inner
    training subjects, counted on the inner held-out ones: a kind whose best threshold does not
    carry over between subjects loses), then its threshold on all the training views."""
    prepared = _prepared(views, method)
    subjects = _subjects(views)
    if len(kinds) > 1 and inner and len(subjects) > 2:
        scores = [(inner_f1(prepared, kind, subjects, inner), -kinds.index(kind), kind) for kind in kinds]
        kinds = (max(scores)[2],)
    best = max((_best_threshold(prepared, k) + (k,) for k in kinds), key=lambda x: x[0])
    return Rule(best[2], best[1])


def _subjects(views):
    return sorted({v.subject_of[s.clip] for v in views for s in v.segments})


def inner_f1(prepared, kind, subjects, inner=5):
    """Pooled F1 of rule ``kind`` over an inner subject-fold cross-validation of ``prepared``
    (threshold chosen on the inner training subjects, counted on the inner held-out ones)."""
    counts = np.zeros(4)
    for held in subject_folds(subjects, inner):
        _, t = _best_threshold(prepared, kind, set(subjects) - held)
        for v, good, keep, rel, rows in prepared:
            take = np.array([v.subject_of[v.segments[r].clip] in held for r in rows], bool)
            u = normalised(kind, good[take], keep[take])
            counts += decision_counts(u >= _cut(kind, t), keep[take], rel[take])
    return f1_of(counts)


SPREAD_POWERS = (0.0, 0.25, 0.5, 0.75, 1.0)


def choose_scaled_rule(views, name, powers=SPREAD_POWERS, inner=5):
    """(Scaled ranking, absolute Rule) for method ``name``: the power of the spread by an inner
    subject-fold cross-validation of pooled F1, then the threshold on all the training views.
    ``name`` may be a tuple of method names (the same ranking with other spreads): the name is
    then chosen with the power."""
    subjects = _subjects(views)
    names = (name,) if isinstance(name, str) else tuple(name)
    candidates = [Scaled(n, float(p)) for n in names for p in powers]
    method = candidates[0]
    if len(candidates) > 1 and inner and len(subjects) > 2:
        f1 = [inner_f1(_prepared(views, c), "absolute", subjects, inner) for c in candidates]
        method = candidates[int(np.argmax(f1))]  # the first of the best: the smaller power
    return method, Rule("absolute", _best_threshold(_prepared(views, method), "absolute")[1])


def mean_fast_ap(view, method, cross=False):
    good, _ = method.apply(view)
    keep, rel, rows = view.masks(cross)
    ap = fast_ap(good[rows], keep, rel)
    return float(np.nanmean(ap)) if np.isfinite(ap).any() else 0.0


def training_score(views, method):
    """What the choosers maximise: the mean over query sets of (AP + cross-subject AP) / 2."""
    return float(np.mean([(mean_fast_ap(v, method) + mean_fast_ap(v, method, cross=True)) / 2 for v in views]))


def choose_method(views, methods):
    """The method (ranking) with the best :func:`training_score` on the training ``views``."""
    scored = [(training_score(views, m), i) for i, m in enumerate(methods)]
    return methods[max(scored)[1]]


def fusion_grid(members, weights=(0.0, 1.0, 2.0), ks=(10.0, 60.0), feedback=(0, 1)):
    """Fusion candidates: every weight combination with at least two members, each k, with and
    without feedback."""
    import itertools
    out = []
    for ws in itertools.product(weights, repeat=len(members)):
        if sum(1 for w in ws if w) < 2:
            continue
        nz = [w for w in ws if w]
        if min(nz) != 1.0 and len(set(nz)) == 1:
            continue  # (2, 2, 0) ranks as (1, 1, 0)
        for k in ks:
            for fb in feedback:
                out.append(Fusion(tuple(members), tuple(ws), k, fb))
    return out


def score_fusion_grid(members, anchor="dtw_3d", weights=(0.0, 0.1, 0.25, 0.5), feedback=(0, 1)):
    """:class:`ScoreFusion` candidates: ``anchor`` weighted 1 and every other member of
    ``members`` weighted each of ``weights`` (at least one above 0), with and without feedback."""
    import itertools
    others = [m for m in members if m != anchor]
    out = []
    for ws in itertools.product(weights, repeat=len(others)):
        if any(ws):
            for fb in feedback:
                out.append(ScoreFusion((anchor,) + tuple(others), (1.0,) + tuple(ws), feedback=fb))
    return out


# ---------------------------------------------------------------------------------------------
# the protocol

@dataclass
class Held:
    """What one fold chose (on its training view) and the held-out units' measures."""

    subjects: frozenset
    method: object
    rule: object
    units: list = field(default_factory=list)   # (set, qid, class, ap, xap)
    counts: dict = field(default_factory=dict)  # set -> (tp, fp, fn, tn)


def cross_validate(sets, folds, choose, progress=None):
    """Run ``choose(train_views) -> (method, rule)`` on each fold's training subjects and apply
    its choice unchanged to the held-out subjects' queries. ``sets`` {set name: Labelled}."""
    out = []
    for i, held in enumerate(folds):
        train = {n: d.train_view(held) for n, d in sets.items()}
        subject_of = next(iter(sets.values())).subject_of
        seen = {c for v in train.values() for c in list(v.clips) + list(v.classes_of) + list(v.subject_of)}
        seen |= {s.clip for v in train.values() for s in v.segments}
        seen |= {c for v in train.values() for t in v.seeds.values() for c in t.clips}
        leaked = [c for c in seen if subject_of[c] in held]
        if leaked:  # the views are built to exclude them; this guards the views themselves
            raise AssertionError(f"training view shows held-out clips {leaked[:3]}")
        method, rule = choose(train)
        out.append(apply_choice(sets, held, method, rule))
        if progress is not None:
            progress(i + 1, len(folds), out[-1])
    return out


def apply_choice(sets, held, method, rule):
    """The measures of ``method`` and ``rule`` on the queries of subjects ``held``."""
    res = Held(frozenset(held), method, rule)
    for name, d in sets.items():
        test = d.test_view(held)
        if not test.units():
            continue
        good, own = method.apply(test)
        keep, rel, rows = test.masks()
        xkeep, xrel, _ = test.masks(cross=True)
        aps = exact_ap(good[rows], keep, rel)
        xaps = exact_ap(good[rows], xkeep, xrel)
        segs = test.segments
        for (r, c), a, x in zip(test.units(), aps, xaps):
            res.units.append((name, segs[r].qid, c, a, x))
        res.counts[name] = decision_counts(rule.decide(good[rows], own[rows], keep), keep, rel)
    return res


def summarise_folds(results, set_name=None):
    """Mean AP, mean cross-subject AP and pooled decision measures over the held-out units."""
    units = [u for h in results for u in h.units if set_name is None or u[0] == set_name]
    aps = [u[3] for u in units if u[3] is not None]
    xaps = [u[4] for u in units if u[4] is not None]
    counts = np.sum([c for h in results for s, c in h.counts.items() if set_name is None or s == set_name], axis=0)
    m = measures_from_counts(*[int(x) for x in counts]) if np.ndim(counts) else measures_from_counts(0, 0, 0, 0)
    m.update(map=float(np.mean(aps)) if aps else None, xmap=float(np.mean(xaps)) if xaps else None,
             units=len(aps), xunits=len(xaps))
    return m


def fixed(method, rule):
    """A chooser that chooses nothing: ``method`` and ``rule`` as given (for the tuned figures
    and for methods without choices)."""
    return lambda train: (method, rule)


def rule_only(method, kinds=DEFAULT_KINDS):
    """A chooser for a fixed ranking: only the match rule is chosen on the training views."""
    return lambda train: (method, choose_rule(list(train.values()), method, kinds))


def scaled_rule(name, powers=SPREAD_POWERS):
    """A chooser for method ``name``'s spread-scaled threshold (:func:`choose_scaled_rule`)."""
    return lambda train: choose_scaled_rule(list(train.values()), name, powers)


def method_and_rule(methods, kinds=DEFAULT_KINDS):
    """A chooser that picks the ranking among ``methods`` and then its match rule."""
    def choose(train):
        views = list(train.values())
        m = choose_method(views, methods)
        return m, choose_rule(views, m, kinds)
    return choose
