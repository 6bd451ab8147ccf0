"""Evaluation measures for ranked, thresholded search results, and the evaluation run itself.

The thesis (Bhatia 2010, section 5.2) scores a query by two ratios, defined there as:

* false positive ratio = positive matches that are not positive in the annotation, divided by the
  number of positives in the annotation:  FP / (TP + FN)
* false negative ratio = negative matches that are not negative in the annotation, divided by the
  number of negatives in the annotation:  FN / (FP + TN)

(note the denominators: not the usual rates FP / negatives and FN / positives, which are reported
too as ``fp_rate`` and ``fn_rate``). Precision, recall and F1 come from the same match decisions;
average precision uses the full ranking. The query's own clip is left out of everything.
"""

import math
import time

import numpy as np
from ...io_amc.errors import ParameterError


def confusion(decisions, relevant):
    """(tp, fp, fn, tn) from parallel sequences of match decisions and relevance."""
    d = np.asarray(decisions, dtype=bool)
    r = np.asarray(relevant, dtype=bool)
    return (int(np.sum(d & r)), int(np.sum(d & ~r)), int(np.sum(~d & r)), int(np.sum(~d & ~r)))


def _ratio(a, b):
    return a / b if b else None


def decision_measures(decisions, relevant):
    """Thesis ratios, usual rates, precision, recall, F1 (each None where its denominator is 0)."""
    return measures_from_counts(*confusion(decisions, relevant))


def measures_from_counts(tp, fp, fn, tn):
    """The measures of :func:`decision_measures` from the four counts."""
    precision = _ratio(tp, tp + fp)
    recall = _ratio(tp, tp + fn)
    f1 = _ratio(2 * tp, 2 * tp + fp + fn)  # = 2PR/(P+R), and 0 when nothing relevant was matched
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn,
            "thesis_fp_ratio": _ratio(fp, tp + fn), "thesis_fn_ratio": _ratio(fn, fp + tn),
            "fp_rate": _ratio(fp, fp + tn), "fn_rate": _ratio(fn, tp + fn),
            "precision": precision, "recall": recall, "f1": f1}


def average_precision(relevant_in_rank_order):
    """Mean of precision@k over the ranks k of the relevant items (None when none is relevant)."""
    r = np.asarray(relevant_in_rank_order, dtype=bool)
    if not r.any():
        return None
    hits = np.cumsum(r)
    ranks = np.arange(1, len(r) + 1)
    return float(np.mean(hits[r] / ranks[r]))


def tie_aware_average_precision(scores, relevant):
    """Expected AP when items of equal score come in random order (McSherry and Najork 2008).

    ``scores`` and ``relevant`` are in rank order; equal scores form one tied group. Without ties
    this equals :func:`average_precision`; a technique that cannot tell clips apart gets no credit
    from the order they happen to be listed in."""
    r = np.asarray(relevant, dtype=bool)
    total = int(r.sum())
    if total == 0:
        return None
    s = np.asarray(scores, dtype=np.float64)
    # equal neighbours are one group: also equal infinities (np.diff gives inf - inf = nan, which
    # split them, so clips a technique did not rank counted in the order they were listed) and NaNs
    same = (s[1:] == s[:-1]) | (np.isnan(s[1:]) & np.isnan(s[:-1]))
    cut = np.nonzero(~same)[0] + 1
    ap, n_before, r_before = 0.0, 0, 0
    for group in np.split(np.arange(len(s)), cut):
        n, k = len(group), int(r[group].sum())
        if k:
            j = np.arange(1, n + 1)
            within = (j - 1) * (k - 1) / (n - 1) if n > 1 else np.zeros(1)
            ap += float(np.sum(k / n * (r_before + 1 + within) / (n_before + j)))
        n_before += n
        r_before += k
    return ap / total


def random_average_precision(n, relevant):
    """Exact expected AP of a uniformly random ranking of ``n`` items, ``relevant`` of them relevant.

    E[AP] = 1/R sum_k 1/k E[rel_k (1 + #relevant above k)] = 1/N sum_k [1/k + (k-1)(R-1)/(k(N-1))]
          = (H_N + (R-1)/(N-1) (N - H_N)) / N."""
    if relevant <= 0 or n <= 0:
        return None
    if n == 1:
        return 1.0
    h = float(np.sum(1.0 / np.arange(1, n + 1)))
    return (h + (relevant - 1) / (n - 1) * (n - h)) / n


def score_ranking(matches, classes_of, cls, own_clip="", universe=()):
    """Measures of one query's ranking. ``matches`` best first (objects with .clip and .match),
    ``classes_of`` {clip: classes}; clips without labels are left out, as is ``own_clip``.
    ``universe``: the library's clips; a labelled one the ranking lacks (a technique skipped it:
    a skeleton without its joints, a file it could not read) counts as ranked after every ranked
    clip, all such clips tied, and not matched, as the held-out tables count it. Before, it was
    left out, so a relevant clip a technique could not rank cost it nothing."""
    ranked = [m for m in matches if m.clip != own_clip and m.clip in classes_of]
    listed = {m.clip for m in ranked}
    missing = sorted(c for c in set(universe) - listed if c != own_clip and c in classes_of)
    relevant = [cls in classes_of[m.clip] for m in ranked] + [cls in classes_of[c] for c in missing]
    decisions = [bool(m.match) for m in ranked] + [False] * len(missing)
    out = decision_measures(decisions, relevant)
    scores = [getattr(m, "score", k) for k, m in enumerate(ranked)]  # no score: every rank distinct
    scores += [np.nan] * len(missing)   # one tie group after the ranked clips (NaN equals no score)
    out["ap"] = tie_aware_average_precision(scores, relevant)
    out["random_ap"] = random_average_precision(len(relevant), sum(relevant))
    out["ranked"] = len(ranked)
    out["unranked"] = len(missing)
    out["relevant"] = int(sum(relevant))
    out["matched"] = int(sum(decisions))
    return out


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def summarise(per_query):
    """Totals over a technique's queries: pooled counts give the ratios, AP is averaged (mAP)."""
    tp, fp, fn, tn = (sum(q[k] for q in per_query) for k in ("tp", "fp", "fn", "tn"))
    base = measures_from_counts(tp, fp, fn, tn)
    base["map"] = _mean([q["ap"] for q in per_query])
    base["random_map"] = _mean([q["random_ap"] for q in per_query])
    base["seconds"] = float(sum(q.get("seconds", 0.0) for q in per_query))
    return base


def evaluation_warnings(index, labels, queries, labels_path="labels.tsv"):
    """What would make an evaluation's figures mean less than they seem, as sentences: library
    clips without a labels row (left out of every scored ranking) and queries whose class no
    other labelled clip has (their AP is n/a and left out of the mean)."""
    out = []
    known = index.clips()
    clips = sorted(known)
    labelled = {c: l for c, l in labels.items() if c in known}
    missing = [c for c in clips if c not in labels]
    if missing:
        shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        out.append(f"{len(missing)} of {len(clips)} library clips have no row in {labels_path} and are left out "
                   f"of the scored rankings ({shown})")
    for q in queries:
        if not any(q.cls in l.classes for c, l in labelled.items() if c != q.clip):
            out.append(f"query {q.name}: no other labelled clip of the library has class {q.cls!r}; its AP is n/a "
                       "and left out of the mean")
    return out


def run_evaluation(index, techniques, queries, labels, progress=None, built=None):
    """Search every query with every technique over ``index`` and score the rankings.

    ``labels`` {clip: Label}; ``built`` {query name: Query} already made from ``queries`` (else
    made here); returns a JSON-ready dict (see report.py for its layout)."""
    classes_of = {c: tuple(l.classes) for c, l in labels.items()}
    result = {"library": index.library, "clips": None, "queries": [], "techniques": {}}
    result["queries"] = [{"name": q.name, "clip": q.clip, "start": q.start, "end": q.end, "class": q.cls}
                         for q in queries]
    query_objs = built or {q.name: index.query(f"{q.clip}:{q.start}-{q.end}") for q in queries}
    library = list(index.clips())   # every clip file found: one a technique skipped is a miss
    for tech in techniques:
        t0 = time.perf_counter()
        entries = index.entries(tech)
        build = time.perf_counter() - t0
        result["clips"] = len(entries)
        rows = []
        for q in queries:
            t1 = time.perf_counter()
            matches = index.search(query_objs[q.name], tech, top=None, entries=entries)
            seconds = time.perf_counter() - t1
            row = score_ranking(matches, classes_of, q.cls, own_clip=q.clip, universe=library)
            row.update(query=q.name, seconds=seconds,
                       top=[m.to_dict() for m in matches if m.clip != q.clip][:10])
            rows.append(row)
            if progress is not None:
                progress(tech.name, q.name)
        result["techniques"][tech.name] = {
            "title": getattr(tech, "title", "") or tech.name, "params": _plain(tech.params),
            "index_seconds": build, "queries": rows, "overall": summarise(rows)}
    return result


def _plain(params):
    out = {}
    for k, v in params.items():
        if isinstance(v, np.generic):
            v = v.item()
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, float) and not math.isfinite(v):
            v = str(v)
        elif not isinstance(v, (int, float, str, bool, type(None), list, tuple, dict)):
            v = str(v)
        out[k] = v
    return out


BENCH_CLIPS = ("09_06", "35_01", "16_15", "05_04", "143_35", "09_12", "55_02", "17_10", "60_08", "135_02")


def time_pairs(index, techniques, clips=BENCH_CLIPS, progress=None):
    """The thesis's timing test (section 5.1): every clip as a whole-clip query against every clip
    (len(clips)**2 ordered pairs, self pairs included) with each technique.

    Per technique: seconds to compute the clips' features (from ready MotionData, no cache) and
    seconds for all pairs (search only: features come from the cache, query data is prepared)."""
    missing = [c for c in clips if c not in index.clips()]
    if missing:
        raise ParameterError(f"bench clip(s) not in the library: {', '.join(missing)}")
    queries = {c: index.query(c) for c in clips}
    rows = []
    for tech in techniques:
        t0 = time.perf_counter()
        for c in clips:
            tech.features(queries[c].data)
        feature_s = time.perf_counter() - t0
        entries = {e.clip: e for e in index.entries(tech) if e.clip in queries}
        pairs = {ec: tech.prepare([entries[ec]], motion=index.motion) for ec in clips}
        t0 = time.perf_counter()
        for qc in clips:
            for ec in clips:
                tech.search(queries[qc], pairs[ec], top=None)
        pair_s = time.perf_counter() - t0
        n = len(clips) ** 2
        rows.append({"technique": tech.name, "features_seconds": feature_s, "pairs": n,
                     "seconds": pair_s, "seconds_per_pair": pair_s / n})
        if progress is not None:
            progress(rows[-1])
    return rows
