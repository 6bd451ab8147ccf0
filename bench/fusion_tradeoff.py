"""Fusion against its best member on held-out subjects: the rankings tried for issue 10's goal
"fusion >= its best member" (docs/generalisation.md), each a fixed configuration applied to every
leave-one-subject-out fold of the score tables of bench/generalisation.py (made on the first run).

    nice .venv/bin/python bench/fusion_tradeoff.py [--tables /tmp/motion_index_tables]

Prints held-out mean AP and cross-subject AP (pooled over tsv, clips and windows) of dtw_3d,
fusion as shipped (standard scores), the reciprocal rank fusion of the earlier default with other
member weights and k, members weighted per query by their own score
separation, the hub correction applied to features and dtw_quat, and the actor-aware fusion; then
the *intrusions* of each ranking: per unit with another subject's relevant clip, how many of the
query subject's clips of other classes rank above the first of them (the failure issue 10 began
with, which cross-subject AP cannot see: it removes the query subject's clips). The actor of a
clip is its subject (on the CMU clips, its skeleton file).
"""

import argparse
import os
import pathlib
import sys
from dataclasses import dataclass

import numpy as np

from motion_index.indexers.evaluation import folds as F
from motion_index.indexers.evaluation.heldout import QUERY_SETS, Tables, _row, shipped_fusion
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.library.labels import read_labels, read_queries

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))
MEMBERS = ("features", "dtw_quat", "dtw_3d")


def own_clips(view):
    return np.array([[c == s.clip for c in view.clips] for s in view.segments])


def hubness(view, name, neighbours=5):
    """Each clip's mean of its ``neighbours`` best goodness over the other clips' middles."""
    g = np.array(view.seed_good(name), np.float64)
    g[~np.isfinite(g)] = -np.inf
    np.fill_diagonal(g, -np.inf)
    best = -np.sort(-g, axis=0)[:neighbours]
    return np.nan_to_num(np.nanmean(np.where(np.isfinite(best), best, np.nan), axis=0))


def fused(ranks, weights, k):
    """sum_m w_m / (k + rank_m); ``weights`` may be arrays broadcasting over the ranks."""
    return sum(w / (k + r) for w, r in zip(weights, ranks))


@dataclass(frozen=True)
class HubCorrected:
    """A member's goodness minus ``alpha`` times its hubness (as dtw_3d's ``hub`` does)."""
    name: str
    alpha: float

    def good(self, view, seeds=False):
        g = np.array(view.seed_good(self.name) if seeds else view.good(self.name), np.float64)
        return g - self.alpha * hubness(view, self.name)[None, :] if self.alpha else g

    def apply(self, view):
        return self.good(view), view.own_match(self.name)

    def label(self):
        return f"{self.name} hub {self.alpha:g}"


@dataclass(frozen=True)
class Variant:
    """Reciprocal rank fusion of MEMBERS with the shipped feedback (the best other clip's middle
    searched too) and one of: per-member hub corrections ``alphas``; per-query weights from each
    member's score separation to the power ``separation`` (0: off); for clips of another actor
    than the query's, the weights ``other`` instead of ``weights`` (None: the same)."""
    weights: tuple = (1.0, 1.0, 1.0)
    k: float = 10.0
    feedback: int = 1
    alphas: tuple = (0.0, 0.0, 0.0)
    separation: float = 0.0
    other: tuple = None

    def _ranks(self, view, seeds):
        return [F.competition_ranks(HubCorrected(m, a).good(view, seeds)) for m, a in zip(MEMBERS, self.alphas)]

    def _weights(self, view, seeds, query_actor, clip_actor):
        w = [np.float64(x) for x in self.weights]
        if self.separation:
            own = np.eye(len(view.clips), dtype=bool) if seeds else own_clips(view)
            sep = []
            for m in MEMBERS:
                g = np.array(view.seed_good(m) if seeds else view.good(m), np.float64)
                g = np.where(own | ~np.isfinite(g), np.nan, g)
                top = -np.sort(-np.nan_to_num(g, nan=-np.inf), axis=1)[:, :5].mean(axis=1)
                z = (top - np.nanmean(g, axis=1)) / np.maximum(np.nanstd(g, axis=1), 1e-12)
                sep.append(np.maximum(z, 0.0) ** self.separation)
            total = np.maximum(np.sum(sep, axis=0), 1e-12)
            w = [x * len(MEMBERS) * s[:, None] / total[:, None] for x, s in zip(w, sep)]
        if self.other is not None:
            same = query_actor[:, None] == clip_actor[None, :]
            w = [np.where(same, x, o) for x, o in zip(w, self.other)]
        return w

    def apply(self, view):
        clip_actor = np.array([view.subject_of[c] for c in view.clips])
        query_actor = np.array([view.subject_of[s.clip] for s in view.segments])
        score = fused(self._ranks(view, False), self._weights(view, False, query_actor, clip_actor), self.k)
        if self.feedback:
            seed = np.argmax(np.where(own_clips(view), -np.inf, score), axis=1)
            again = fused(self._ranks(view, True), self._weights(view, True, clip_actor, clip_actor), self.k)
            score = score + again[seed]
        return score, view.own_match("dtw_3d")

    def label(self):
        return repr(self)


def intrusions(method, view):
    """Mean, per unit with another subject's relevant clip, of the query subject's clips of other
    classes ranked above the first such clip."""
    good, _ = method.apply(view)
    keep, rel, rows = view.masks(cross=True)
    actor = np.array([view.subject_of[c] for c in view.clips])
    names = np.array(view.clips)
    counts = []
    for u, (r, cls) in enumerate(view.units()):
        if not rel[u].any():
            continue
        q = view.segments[r]
        other_class = np.array([cls not in view.classes_of.get(c, ()) for c in view.clips])
        mine = (actor == view.subject_of[q.clip]) & (names != q.clip) & other_class
        counts.append(int((good[r][mine] > good[r][rel[u]].max()).sum()))
    return float(np.mean(counts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", default=str(DATA / "asfamc"))
    ap.add_argument("--labels", default=str(DATA / "labels.tsv"))
    ap.add_argument("--queries", default=str(DATA / "queries.tsv"))
    ap.add_argument("--cache", default="/tmp/motion_index_features", help="feature cache folder")
    ap.add_argument("--tables", default="/tmp/motion_index_tables", help="score table folder")
    args = ap.parse_args(argv)
    index = LibraryIndex(args.library, cache=args.cache, labels=args.labels)
    tables = Tables(index, read_labels(args.labels), read_queries(args.queries), cache_dir=args.tables)
    shipped = shipped_fusion()
    names = list(dict.fromkeys(list(MEMBERS) + list(shipped.members)))
    data = {s: tables.labelled(names, s) for s in QUERY_SETS}
    folds = F.subject_folds(data["clips"].subjects())
    rows = [("dtw_3d alone (the default)", F.Single("dtw_3d")),
            ("fusion as shipped (" + shipped.label() + ")", shipped),
            ("fusion of ranks (1, 1, 1), k 10, feedback (the earlier default)", Variant())]
    rows += [(f"weights {w}, feedback", Variant(weights=w)) for w in ((1, 1, 2), (1, 1, 3), (1, 1, 4))]
    rows += [(f"weights {w}, no feedback", Variant(weights=w, feedback=0)) for w in ((1, 0, 3), (0, 1, 3))]
    rows += [("k 60, feedback", Variant(k=60.0))]
    rows += [(f"per-query separation weights, power {p:g}", Variant(separation=p)) for p in (1, 2, 4)]
    rows += [(f"hub {a:g} on features and dtw_quat", Variant(alphas=(a, a, 0.0))) for a in (0.5, 1.0)]
    rows += [(f"{m} alone, hub {a:g}", HubCorrected(m, a)) for m in MEMBERS[:2] for a in (0.0, 0.25, 0.5, 1.0)]
    rows += [("actor-aware: dtw_3d alone for other actors' clips", Variant(other=(0, 0, 1), feedback=0)),
             ("the same, equal total weight (0, 0, 3)", Variant(other=(0, 0, 3), feedback=0))]
    print(f"{len(folds)} folds (leave one subject out); held-out figures pooled over {', '.join(QUERY_SETS)}")
    print(f"{'ranking':54s} {'mAP':>6s} {'xAP':>6s}  intrusions (clips, windows)")
    for label, method in rows:
        held = _row(label, data, folds, F.fixed(method, F.Rule("own")))["heldout"]["all"]
        extra = ""
        if not isinstance(method, HubCorrected):
            extra = f"  {intrusions(method, data['clips']):.2f}, {intrusions(method, data['windows']):.2f}"
        print(f"{label:54s} {held['map']:6.3f} {held['xmap']:6.3f}{extra}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
