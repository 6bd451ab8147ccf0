"""Mean average precision of the "features" technique on the shared CMU labels and queries.

For each query in queries.tsv the technique ranks every clip of labels.tsv; a clip is relevant when
its classes contain the query's class; the query's own clip is left out. AP is taken over the full
ranking (clips with equal scores in random order, averaged); queries without any relevant clip
(kick: its only clip is the query's own) are reported but not averaged. A random ranking's
expected AP is printed beside each figure.

    .venv/bin/python bench/features_map.py                      # default configuration
    .venv/bin/python bench/features_map.py --sweep              # the configurations compared
    .venv/bin/python bench/features_map.py --sweep --clip-queries 4   # + leave-one-out clip queries

``--clip-queries S`` adds a larger, untuned query set: from every labelled clip, its middle S
seconds, once per class of the clip that at least one other clip shares; relevant = the other
clips of that class. Its mean AP (and the mean over classes, so that walk does not dominate) is
printed after the queries.tsv figures.
"""

import argparse
import csv
import pathlib
import sys
import time

import numpy as np

from motion_index.indexers import technique
from motion_index.indexers.base import Query
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc.clip import load_clip

ROOT = pathlib.Path(__file__).resolve().parents[1]


def read_tsv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def average_precision(ranked, relevant):
    hits, total = 0, 0.0
    for i, c in enumerate(ranked, start=1):
        if c in relevant:
            hits += 1
            total += hits / i
    return total / max(len(relevant), 1)


def expected_ap(matches, relevant, draws=200, seed=0):
    """AP with clips of equal score in random order (mean over draws): exact hits leave most clips
    tied at score 1, whose library order would otherwise decide their AP."""
    scores = np.array([m.score for m in matches])
    clips = [m.clip for m in matches]
    if len(np.unique(scores)) == len(scores):
        return average_precision(clips, relevant)
    rng = np.random.default_rng(seed)
    aps = []
    for _ in range(draws):
        order = np.lexsort((rng.random(len(scores)), scores))
        aps.append(average_precision([clips[i] for i in order], relevant))
    return float(np.mean(aps))


def random_ap(clips, relevant, draws=500, seed=1):
    """Expected AP of a random ranking of the same clips (simulated)."""
    rng = np.random.default_rng(seed)
    return float(np.mean([average_precision(list(rng.permutation(clips)), relevant) for _ in range(draws)]))


def _f1(s, r, t):
    tp, fp, fn = np.sum((s <= t) & r), np.sum((s <= t) & ~r), np.sum((s > t) & r)
    return 2 * tp / max(2 * tp + fp + fn, 1)


def best_threshold(per_query):
    """Global threshold t (score <= t is a match) maximising the mean over queries of F1, so that
    the big walk class does not decide alone; queries without relevant clips are left out.
    ``per_query``: list of (scores, relevant) arrays. Returns (mean F1, t, pooled F1 at t)."""
    per_query = [(np.asarray(s), np.asarray(r, dtype=bool)) for s, r in per_query if np.any(r)]
    pooled_s = np.concatenate([s for s, _ in per_query])
    pooled_r = np.concatenate([r for _, r in per_query])
    best = (0.0, None, 0.0)
    for t in np.unique(pooled_s[np.isfinite(pooled_s)]):
        f1 = float(np.mean([_f1(s, r, t) for s, r in per_query]))
        if f1 > best[0]:
            best = (f1, float(t), _f1(pooled_s, pooled_r, t))
    return best


def load(data_dir):
    labels = read_tsv(data_dir / "labels.tsv")
    queries = read_tsv(data_dir / "queries.tsv")
    clips = {}
    for row in labels:
        amc = data_dir / "asfamc" / row["subject"] / f"{row['clip']}.amc"
        clips[row["clip"]] = load_clip(str(amc))
    datas = {name: motion_data(c) for name, c in clips.items()}
    classes = {row["clip"]: set(row["classes"].split(",")) for row in labels}
    qdata = [(q, motion_data(clips[q["clip"]], start=int(q["start_frame"]), end=int(q["end_frame"])))
             for q in queries]
    return datas, classes, qdata, clips


def clip_queries(datas, classes, seconds):
    """(query id, class, MotionData) for the middle ``seconds`` of every clip, once per class
    that another clip shares."""
    out = []
    for name, d in datas.items():
        n = min(len(d.positions), int(round(seconds * d.fps)))
        a = (len(d.positions) - n) // 2
        fm = d.frame_map
        seg = d.segment(int(fm[a]), int(fm[a + n - 1]))
        for c in sorted(classes[name]):
            if any(c in k for o, k in classes.items() if o != name):
                out.append((name, c, seg))
    return out


def evaluate_clip_queries(params, datas, classes, clips, seconds):
    """Mean AP of the clip queries (see ``clip_queries``): over queries and over classes."""
    t = technique("features", **params)
    entries = [Entry(n, "", t.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]
    per_class = {}
    for name, c, seg in clip_queries(datas, classes, seconds):
        ranking = t.search(Query(seg, name, label=c), entries, top=None)
        others = [m for m in ranking if m.clip != name]
        relevant = {o for o, k in classes.items() if c in k and o != name}
        per_class.setdefault(c, []).append(expected_ap(others, relevant, draws=20))
    all_aps = [a for v in per_class.values() for a in v]
    return float(np.mean(all_aps)), float(np.mean([np.mean(v) for v in per_class.values()])), len(all_aps), \
        {c: float(np.mean(v)) for c, v in per_class.items()}


def evaluate(params, datas, classes, qdata, clips, verbose=True, joints=None):
    t = technique("features", **params)
    entries = [Entry(n, "", t.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]
    aps, rand, times, pairs = {}, {}, [], []
    for q, qd in qdata:
        relevant = {c for c, k in classes.items() if q["class"] in k and c != q["clip"]}
        t0 = time.perf_counter()
        ranking = t.search(Query(qd, q["clip"], int(q["start_frame"]), int(q["end_frame"]), q["class"]),
                           entries, top=None, joints=joints)
        times.append(time.perf_counter() - t0)
        others = [m for m in ranking if m.clip != q["clip"]]
        ranked = [m.clip for m in others]
        pairs.append((np.array([m.score for m in others]), np.array([m.clip in relevant for m in others])))
        if not relevant:
            if verbose:
                print(f"  {q['query']:10s} no relevant clip besides the query's own: not averaged")
            continue
        aps[q["query"]] = expected_ap(others, relevant)
        rand[q["query"]] = random_ap(ranked, relevant)
        if verbose:
            print(f"  {q['query']:10s} AP {aps[q['query']]:.3f}   random {rand[q['query']]:.3f}   "
                  f"({len(relevant)} relevant of {len(ranked)})  top: {' '.join(ranked[:5])}")
    mean_ap = float(np.mean(list(aps.values())))
    mean_rand = float(np.mean(list(rand.values())))
    if verbose:
        print(f"  mean AP {mean_ap:.3f} over {len(aps)} queries (random {mean_rand:.3f}); "
              f"search {1000 * np.mean(times):.1f} ms per query over {sum(len(d.positions) for d in datas.values())} frames")
        f1, thr, pooled = best_threshold(pairs)
        print(f"  global threshold maximising mean per-query F1 (score <= t is a match): t = {thr:.4f}  "
              f"(mean F1 {f1:.3f}, pooled F1 {pooled:.3f})")
    return mean_ap, aps


SWEEP = [
    {"feature_set": "thesis19", "mode": "exact", "hysteresis": False},
    {"feature_set": "thesis19", "mode": "ranked", "weighting": "segments"},
    {"feature_set": "thesis19", "mode": "ranked", "weighting": "frames"},
    {"feature_set": "mueller39", "mode": "exact"},
    {"feature_set": "mueller39", "mode": "ranked", "hysteresis": False, "weighting": "frames"},
    {"feature_set": "mueller39", "mode": "ranked", "weighting": "segments"},
    {"feature_set": "mueller39", "mode": "ranked", "weighting": "frames"},
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "cmu"))
    ap.add_argument("--sweep", action="store_true", help="compare the configurations in SWEEP")
    ap.add_argument("--clip-queries", type=float, default=0, metavar="S",
                    help="also the leave-one-out queries: the middle S seconds of every clip")
    args = ap.parse_args(argv)
    data_dir = pathlib.Path(args.data)
    t0 = time.perf_counter()
    loaded = load(data_dir)
    print(f"loaded {len(loaded[0])} clips, {len(loaded[2])} queries in {time.perf_counter() - t0:.1f} s")
    configs = SWEEP if args.sweep else [{}]
    for params in configs:
        print(params or "defaults", technique("features", **params).params)
        evaluate(params, *loaded)
        if args.clip_queries:
            datas, classes, _, clips = loaded
            m, mc, n, per = evaluate_clip_queries(params, datas, classes, clips, args.clip_queries)
            print(f"  clip queries ({args.clip_queries:g} s from the middle of every clip): mean AP {m:.3f} over {n} "
                  f"queries, mean over {len(per)} classes {mc:.3f}  ("
                  + " ".join(f"{c} {v:.2f}" for c, v in sorted(per.items())) + ")")


if __name__ == "__main__":
    sys.exit(main())
