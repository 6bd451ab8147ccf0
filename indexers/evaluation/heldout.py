"""The held-out evaluation run: score tables of every query set for every method over a library
index, then the subject-disjoint folds of ``folds.py`` (used by ``evaluate --folds`` and
``bench/generalisation.py``).

Methods are technique labels: a technique name, optionally with parameters after ``/``
(``dtw_3d/weighting=none,mirror=false``), so that a parameter variant is one more table and its
choice is made on folds like any other.
"""

import json

import numpy as np

from ...io_amc.errors import MotionIndexError
from ..base import Query
from ..registry import technique
from ..library.index import clip_frames, clip_motion_data, read_library_clip
from .folds import (Labelled, Rule, Single, apply_choice, cross_validate, exact_ap, fixed, fusion_grid,
                    method_and_rule, rule_only, scaled_rule, score_fusion_grid, summarise_folds)
from .folds import Fusion as FusionRanking
from .folds import ScoreFusion as ScoreRanking
from .score_table import cached_table, check_tables_folder, query_set, rank_table, table_path

QUERY_SETS = ("tsv", "clips", "windows")
# the fusion grid of the tenth stop (fusion's combine="scores"): dtw_3d weighted 1, the others relative to it
SCORE_MEMBERS = ("dtw_3d", "features", "dtw_quat", "pca_svd")


def parse_label(label):
    """(technique name, params) from ``name`` or ``name/key=value,key=value`` (JSON values)."""
    name, _, rest = label.partition("/")
    params = {}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        try:
            params[k] = json.loads(v)
        except json.JSONDecodeError:
            params[k] = v
    return name, params


class Tables:
    """Computes (or reads from ``cache_dir``) the score tables of a labelled library index.
    ``clips``: the clip ids to use (default: every library clip), e.g. those a build indexed, so
    that a clip the build skipped is not read again."""

    def __init__(self, index, labels, tsv=None, cache_dir=None, progress=None, seed=None, clips=None,
                 unreadable=False):
        self.index = index
        self.labels = labels
        known = index.clips()
        use = known if clips is None else set(clips) & set(known)
        self.clip_ids = sorted(c for c in labels if c in use)
        self.tsv = list(tsv or [])
        self.cache_dir = cache_dir
        self.progress = progress
        self._clips = {}
        self._entries = {}
        self._spreads = {}
        self.frames = {}   # {clip: (file frame count, file frames per second)}
        for c in self.clip_ids:
            try:
                count, _, fps = clip_frames(self.clip(c))
            except (MotionIndexError, OSError):
                if not unreadable:   # ``unreadable``: left out, as the build will leave it out
                    raise
                continue
            self.frames[c] = (count, fps)
        self.clip_ids = [c for c in self.clip_ids if c in self.frames]
        self._keep_tsv()
        self.seed = seed

    def _keep_tsv(self):
        # a query of a clip without a labels row (or one left out) has no subject to hold it out
        # with: it was a KeyError once the folds were made
        kept = set(self.clip_ids)
        self.tsv = [q for q in self.tsv if q.clip in kept]

    def keep(self, clips):
        """Only ``clips`` from now on (those a build indexed, known once it has run)."""
        clips = set(clips)
        self.clip_ids = [c for c in self.clip_ids if c in clips]
        self.frames = {c: self.frames[c] for c in self.clip_ids}
        self._keep_tsv()
        self._entries, self._spreads = {}, {}
        return self

    def check(self, methods, sets, seeds=True):
        """Refuse now, before any table is computed, a ``cache_dir`` the tables cannot be kept in, or
        a file that is not a table this program wrote at the name of a table of ``methods`` for
        ``sets`` (and the seed set): :func:`check_tables_folder`. The names are those of the clips
        known now (every labelled clip that reads); a clip the build then skips changes the names,
        and a file at one of those is refused when its table is wanted, as before."""
        if self.cache_dir is None:
            return
        planned = []
        for set_name in list(sets) + (["seeds"] if seeds else []):
            segs = self.segments(set_name)
            for label in methods:
                name, params = parse_label(label)
                path = table_path(self.cache_dir, f"{label}-{set_name}", self._table_params(name, params),
                                  self.clip_ids, segs)
                planned.append((path, self.clip_ids, segs))
        check_tables_folder(self.cache_dir, planned)

    def _table_params(self, name, params):
        tech = technique(name, **params)
        return tech.cache_key() | {"_class": name, "_search": {k: str(v) for k, v in tech.params.items()}}

    def clip(self, c):
        """The clip ``c`` as read (an AMC clip or a BVH file's canonical motion), read once."""
        if c not in self._clips:
            self._clips[c] = read_library_clip(self.index.clip_path(c))
        return self._clips[c]

    def query_data(self, s):
        return clip_motion_data(self.clip(s.clip), self.index.fps, s.start, s.end)

    def entries(self, name, params):
        key = (name, json.dumps(params, sort_keys=True))
        if key not in self._entries:
            tech = technique(name, **params)
            keep = set(self.clip_ids)
            self._entries[key] = (tech, [e for e in self.index.entries(tech) if e.clip in keep])
        return self._entries[key]

    def segments(self, set_name):
        kw = {} if self.seed is None else {"seed": self.seed}
        return query_set(set_name, self.frames, tsv=self.tsv, **kw)

    def table(self, label, set_name):
        name, params = parse_label(label)
        tech, entries = self.entries(name, params)
        segs = self.segments(set_name)
        show = None if self.progress is None else (lambda d, n: self.progress(label, set_name, d, n))
        return cached_table(self.cache_dir, f"{label}-{set_name}", self._table_params(name, params), entries, segs,
                            lambda: rank_table(tech, entries, segs, self.query_data, label, show))

    def spreads(self, label, set_name):
        """Per query of ``set_name``: the pose spread method ``label``'s match threshold scales by
        (dtw_3d's ``query_pose_spread``), or None when its table's score is not that cost (another
        technique, or two-way scores)."""
        name, params = parse_label(label)
        tech, _ = self.entries(name, params)
        if not hasattr(tech, "query_pose_spread") or tech._two_way_weight() > 0:
            return None
        key = (label, set_name)
        if key not in self._spreads:
            self._spreads[key] = np.array([tech.query_pose_spread(Query(self.query_data(s), clip=s.clip))
                                           for s in self.segments(set_name)])
        return self._spreads[key]

    def labelled(self, labels, set_name, seeds=True):
        """A :class:`Labelled` of query set ``set_name`` for method ``labels`` (seed tables too)."""
        tables = {lb: self.table(lb, set_name) for lb in labels}
        spreads = {lb: self.spreads(lb, set_name) for lb in labels}
        seed = {lb: self.table(lb, "seeds") for lb in labels} if seeds else {}
        classes_of = {c: tuple(self.labels[c].classes) for c in self.clip_ids}
        subject_of = {c: self.labels[c].actor for c in self.clip_ids}
        unit_classes = {q.name: (q.cls,) for q in self.tsv} if set_name == "tsv" else None
        return Labelled(tables, classes_of, subject_of, seed, unit_classes=unit_classes,
                        spreads={k: v for k, v in spreads.items() if v is not None})


RANK_MEMBERS = ("features", "dtw_quat", "dtw_3d")   # reciprocal rank fusion, the default until the tenth stop


def shipped_fusion(decisions=None, feedback=None):
    """fusion's defaults as a ranking over score tables (:class:`ScoreRanking` or
    :class:`FusionRanking`), optionally with other ``decisions`` or ``feedback``."""
    t = technique("fusion")
    p = t.params
    names, weights = tuple(m.name for m in t.members), tuple(t.weights)
    fb = int(p["feedback"] if feedback is None else feedback)
    decisions = decisions or p["decisions"]
    if p["combine"] == "scores":
        return ScoreRanking(names, weights, feedback=fb, feedback_weight=float(p["feedback_weight"]), decisions=decisions)
    return FusionRanking(names, weights, float(p["k"]), fb, float(p["feedback_weight"]), decisions)


def _tuned(data, chooser):
    """The figure on the tuned set: chosen on every subject and measured on the same queries
    (not a result; printed beside the held-out figure to show how much tuning flatters)."""
    method, rule = chooser(dict(data))
    return [apply_choice(data, frozenset(next(iter(data.values())).subjects()), method, rule)]


def _row(label, data, folds, chooser):
    held = cross_validate(data, folds, chooser)
    tuned = _tuned(data, chooser)
    sets = list(data)
    return {"label": label,
            "heldout": {s: summarise_folds(held, s) for s in sets} | {"all": summarise_folds(held)},
            "tuned": {s: summarise_folds(tuned, s) for s in sets} | {"all": summarise_folds(tuned)},
            "chosen": [{"held": sorted(h.subjects), "method": h.method.label(), "rule": h.rule.label()}
                       for h in held],
            "tuned_choice": {"method": tuned[0].method.label(), "rule": tuned[0].rule.label()}}


def heldout_rows(data, methods, folds, fusion=True, grid_weights=(0.0, 1.0), fast=None):
    """One row per ranking: every method with its rule chosen on folds, the same with the
    technique's own threshold, the technique chosen on folds, fusion as shipped (without and
    with feedback) and fusion whose members' weights are chosen on folds."""
    rows = [_row(m, data, folds, rule_only(Single(m))) for m in methods]
    rows += [_row(f"{m} (own threshold)", data, folds, fixed(Single(m), Rule("own"))) for m in methods]
    # the thesis's kind of rule, one global threshold on the technique's score, chosen on folds
    rows += [_row(f"{m} (absolute threshold chosen on folds)", data, folds, rule_only(Single(m), ("absolute",)))
             for m in methods]
    # dtw_3d's spread-scaled threshold (match_scale), its power and threshold chosen on folds
    rows += [_row(f"{m} (spread-scaled threshold chosen on folds)", data, folds, scaled_rule(m))
             for m in methods if all(m in d.spreads for d in data.values())]
    families = {}
    for m in methods:
        families.setdefault(m.partition("/")[0], []).append(m)
    for base, family in families.items():
        if len(family) > 1:
            rows.append(_row(f"{base}: variant chosen on folds", data, folds,
                             method_and_rule([Single(m) for m in family])))
    plain = [m for m in methods if "/" not in m]
    rows.append(_row("technique chosen on folds", data, folds, method_and_rule([Single(m) for m in plain])))
    if len(plain) < len(methods):
        rows.append(_row("technique or variant chosen on folds", data, folds,
                         method_and_rule([Single(m) for m in methods])))
    if fast:  # the candidates for the default: fast enough (bench/scale.py), chosen on folds
        rows.append(_row("fast technique chosen on folds", data, folds,
                         method_and_rule([Single(m) for m in fast])))
    feedback = (0, 1) if all(d.seeds for d in data.values()) else (0,)
    shipped = shipped_fusion()
    if fusion and all(m in methods for m in shipped.members):
        for fb in feedback:
            rows.append(_row(f"fusion as shipped{', feedback' if fb else ', no feedback'}", data, folds,
                             rule_only(shipped_fusion(feedback=fb))))
        # its own decisions: the most reliable member's (as shipped) and the members' majority
        for decisions in ("best", "majority"):
            rows.append(_row(f"fusion as shipped (own decisions: {decisions})", data, folds,
                             fixed(shipped_fusion(decisions=decisions), Rule("own"))))
    if fusion and all(m in methods for m in SCORE_MEMBERS):
        rows.append(_row("fusion of standard scores, weights chosen on folds", data, folds,
                         method_and_rule(score_fusion_grid(SCORE_MEMBERS, feedback=feedback))))
        if 1 in feedback:   # the same grid without feedback (twelfth stop: is feedback worth keeping?)
            rows.append(_row("fusion of standard scores without feedback, weights chosen on folds", data, folds,
                             method_and_rule(score_fusion_grid(SCORE_MEMBERS, feedback=(0,)))))
    if fusion and "dtw_3d" in methods and 1 in feedback:
        # dtw_3d's own feedback (fusion members=dtw_3d): with or without it chosen on folds
        alone = ScoreRanking(("dtw_3d",), (1.0,), feedback=1)
        rows.append(_row("dtw_3d with or without feedback, chosen on folds", data, folds,
                         method_and_rule([Single("dtw_3d"), alone])))
    if fusion and all(m in methods for m in RANK_MEMBERS):
        for fb in feedback:
            fu = FusionRanking(RANK_MEMBERS, (1.0, 1.0, 1.0), 10.0, fb)
            rows.append(_row(f"fusion of ranks (the earlier default){', feedback' if fb else ''}", data, folds,
                             rule_only(fu)))
    if fusion and len(plain) >= 2:
        grid = fusion_grid(plain, grid_weights, ks=(10.0,), feedback=feedback)
        rows.append(_row("fusion of ranks, members chosen on folds", data, folds, method_and_rule(grid)))
    return rows


def class_ap(view, methods):
    """Where the mean AP is lost: {class: (units, subjects that have the class, {method: mean AP of
    its units})} over every query of ``view`` (a :class:`Labelled`, all subjects: no choice is
    involved), tie-aware, the query's own clip left out, as ``evaluate``."""
    units = view.units()
    keep, rel, rows = view.masks()
    aps = {m: exact_ap(view.good(m)[rows], keep, rel) for m in methods}
    out = {}
    for cls in sorted({c for _, c in units}):
        at = [u for u, (_, c) in enumerate(units) if c == cls]
        subjects = {view.subject_of[c] for c in view.clips if cls in view.classes_of.get(c, ())}
        out[cls] = (len(at), len(subjects), {m: float(np.mean([aps[m][u] for u in at])) for m in methods})
    return out


def format_class_ap(per_class, methods):
    """Text lines of :func:`class_ap`, most units first."""
    out = [f"{'class':14s} {'units':>5s} {'subj':>4s} " + " ".join(f"{m:>9s}" for m in methods)]
    for c, (n, s, ap) in sorted(per_class.items(), key=lambda kv: (-kv[1][0], kv[0])):
        out.append(f"{c:14s} {n:5d} {s:4d} " + " ".join(f"{ap[m]:9.3f}" for m in methods))
    return out


def format_rows(rows, sets):
    """Text lines: held-out mAP, cross-subject mAP, F1 (tuned mAP, F1) per query set."""
    f = lambda v: "  n/a" if v is None else f"{v:5.3f}"
    out = [f"{'ranking':36s} " + " | ".join(f"{s + ': mAP  xAP   F1  (tuned mAP F1)':34s}" for s in sets + ["all"])]
    for r in rows:
        cells = [f"{f(r['heldout'][s]['map'])} {f(r['heldout'][s]['xmap'])} {f(r['heldout'][s]['f1'])} "
                 f"({f(r['tuned'][s]['map'])} {f(r['tuned'][s]['f1'])})" for s in sets + ["all"]]
        out.append(f"{r['label']:36s} " + " | ".join(f"{c:34s}" for c in cells))
    return out
