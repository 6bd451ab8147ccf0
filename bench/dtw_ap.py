"""Mean average precision of the DTW techniques over the shared labels and queries (a design aid,
not a test). Every clip is ranked (top=None); the query's own clip is left out.

    .venv/bin/python bench/dtw_ap.py dtw_3d mirror=True
    .venv/bin/python bench/dtw_ap.py dtw_quat distance=geodesic --thresholds
"""

import argparse
import ast
import os
import pathlib
import sys
import time

import numpy as np

from motion_index.io_amc.clip import load_clip
from motion_index.indexers import technique, Query
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import motion_data
from motion_index.indexers.evaluation.measures import average_precision, random_average_precision
from motion_index.indexers.library.labels import read_labels, read_queries

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))


def load_library():
    labels = read_labels(DATA / "labels.tsv")
    clips = {}
    for name in sorted(labels):
        amc = DATA / "asfamc" / name.split("_")[0] / f"{name}.amc"
        clips[name] = load_clip(amc)
    return labels, clips


def evaluate(tech, labels, clips, datas, queries, verbose=True, joints=None):
    entries = [Entry(n, str(clips[n].path), tech.features(datas[n]), datas[n].frame_map, clips[n].frame_count)
               for n in datas]
    aps, rnd, rows = [], [], []
    for q in queries:
        qd = motion_data(clips[q.clip], 30, q.start, q.end)
        t0 = time.perf_counter()
        ms = tech.search(Query(qd, q.clip, q.start, q.end, q.cls), entries, top=None, joints=joints)
        dt = time.perf_counter() - t0
        ranked = [m for m in ms if m.clip != q.clip]
        rel = [q.cls in labels[m.clip].classes for m in ranked]
        ap = average_precision(rel)
        rows.extend((m.score, r) for m, r in zip(ranked, rel))
        if ap is None:
            if verbose:
                print(f"  {q.name:10s} no other relevant clip: AP undefined ({dt:.1f} s)")
            continue
        aps.append(ap)
        rnd.append(random_average_precision(len(rel), sum(rel)))
        if verbose:
            top = " ".join(f"{m.clip}{'+' if r else '-'}" for m, r in list(zip(ranked, rel))[:6])
            print(f"  {q.name:10s} AP {ap:.3f} (random {rnd[-1]:.3f}) {dt:5.1f} s  {top}")
    return float(np.mean(aps)), float(np.mean(rnd)), rows


def best_threshold(rows):
    """Global threshold maximising F1 of the match decisions over all (query, clip) pairs."""
    s = np.array([r[0] for r in rows])
    rel = np.array([r[1] for r in rows])
    best = (0.0, None)
    for t in np.unique(s):
        d = s <= t
        tp, fp, fn = np.sum(d & rel), np.sum(d & ~rel), np.sum(~d & rel)
        f1 = 2 * tp / (2 * tp + fp + fn)
        if f1 > best[0]:
            best = (f1, t)
    return best


def fit_whole(tech, labels, clips, datas, queries):
    """Rows [GC, vertical/p, horizontal/p, p/n, 1] of every (query, clip) whole-clip alignment,
    the least-squares fit to 0 (relevant) / 100 (not), set on ``tech`` for the evaluation."""
    from motion_index.indexers.dtw import dtw, whole_row
    names = list(datas)
    idx, w = tech._joints(names and datas[names[0]].joint_names, None)
    A, rel = [], []
    for q in queries:
        qd = motion_data(clips[q.clip], 30, q.start, q.end)
        for n in names:
            if n == q.clip:
                continue
            feats = tech.features(datas[n])
            cost, path = dtw(tech.plain_cost(qd, feats, idx, w, False), subsequence=False)
            A.append(whole_row(cost, path))
            rel.append(q.cls in labels[n].classes)
    from motion_index.indexers.dtw import fit_warp_regression
    x = fit_warp_regression(A, rel)
    print("whole-clip regression coefficients x =", np.array2string(x, precision=5, separator=", "))
    tech.whole_coefficients = x


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("name")
    ap.add_argument("params", nargs="*", help="key=value technique parameters")
    ap.add_argument("--thresholds", action="store_true", help="print the F1-best global threshold")
    ap.add_argument("--joints", default=None)
    ap.add_argument("--fit-whole", action="store_true",
                    help="whole-clip mode: fit the thesis's warp regression (section 4.1) and print it")
    args = ap.parse_args(argv)
    params = {}
    for kv in args.params:
        k, v = kv.split("=", 1)
        try:
            params[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            params[k] = v
    if args.fit_whole:
        params["mode"] = "whole"
    tech = technique(args.name, **params)
    t0 = time.perf_counter()
    labels, clips = load_library()
    datas = {n: motion_data(c) for n, c in clips.items()}
    queries = read_queries(DATA / "queries.tsv")
    print(f"{len(clips)} clips loaded in {time.perf_counter() - t0:.1f} s; {tech.name} {tech.params}")
    if args.fit_whole:
        fit_whole(tech, labels, clips, datas, queries)
    m, r, rows = evaluate(tech, labels, clips, datas, queries, joints=args.joints)
    print(f"mean AP {m:.3f} (random {r:.3f}) over queries with relevant clips")
    if args.thresholds:
        f1, t = best_threshold(rows)
        print(f"F1-best global threshold {t:.4f} (F1 {f1:.3f}); current {tech.threshold}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
