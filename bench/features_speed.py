"""Query time of the "features" technique over a large library, side by side with the plain
full computation, and a check that the pruned top 10 equals it.

The library is the 95 shared CMU clips' stored features repeated until it holds about --frames
feature rows (30 fps), so the segment statistics are real; every copy but the first has one bit
flipped in a --noise share of its segments so that copies do not all tie. For each feature set it
prints the per-query time of exact hits (eq. 3.1), fuzzy hits and the ranked DTW (pruned top 10)
for the walk query of queries.tsv, then, for --queries random 2-second queries (60 frames at
30 fps cut from the original clips), the ranked top-10 time next to the plain full computation
(every clip's DTW, then sort) and whether scores, clips and locations are identical. Times are
the best of --repeat runs (wall clock; the machine may be shared).

    .venv/bin/python bench/features_speed.py --frames 1000000 --noise 0.2
"""

import argparse
import pathlib
import sys
import time

import numpy as np

from motion_index.indexers import technique
from motion_index.indexers.base import Query
from motion_index.indexers.entries import Entry

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from features_map import ROOT, load  # noqa: E402

QUERY_FRAMES = 60


def best_time(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def same(a, b):
    return [(m.clip, m.score, m.start, m.end) for m in a] == [(m.clip, m.score, m.start, m.end) for m in b]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "cmu"))
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--queries", type=int, default=10, help="random 2-second queries for the ranked comparison")
    ap.add_argument("--sets", default="thesis19,mueller39")
    ap.add_argument("--noise", type=float, default=0.2, help="share of segments with a flipped bit in each copy")
    args = ap.parse_args(argv)
    datas, classes, qdata, clips = load(pathlib.Path(args.data))
    q, qd = qdata[0]
    walk = Query(qd, q["clip"], int(q["start_frame"]), int(q["end_frame"]), q["class"])
    rng = np.random.default_rng(1)
    long = [n for n, d in datas.items() if len(d.positions) >= QUERY_FRAMES + 10]
    randoms = []
    for _ in range(args.queries):
        n = long[rng.integers(len(long))]
        s = int(rng.integers(0, len(datas[n].positions) - QUERY_FRAMES))
        fm = datas[n].frame_map
        randoms.append(Query(datas[n].segment(int(fm[s]), int(fm[s + QUERY_FRAMES - 1])), n))
    for set_name in args.sets.split(","):
        base = technique("features", feature_set=set_name)
        t0 = time.perf_counter()
        one = [Entry(n, "", base.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]
        feat_s = time.perf_counter() - t0
        rows = sum(len(e.features["codes"]) for e in one)
        copies = max(1, int(np.ceil(args.frames / rows)))
        rng = np.random.default_rng(0)
        nf = len(base.feature_names)

        def noisy(f, k):
            """Copy k of a clip's features with one random bit flipped in a --noise share of its
            segments, so that the copies are not all tied."""
            if k == 0 or args.noise <= 0:
                return f
            seg = f["seg_codes"].copy()
            hit = rng.random(len(seg)) < args.noise
            seg[hit] ^= np.left_shift(np.uint64(1), rng.integers(0, nf, size=int(hit.sum())).astype(np.uint64))
            return {**f, "seg_codes": seg}

        entries = [Entry(f"{e.clip}#{k}", "", noisy(e.features, k), e.frame_map, e.frames)
                   for k in range(copies) for e in one]
        segs = sum(len(e.features["seg_codes"]) for e in entries)
        print(f"{set_name}: {len(entries)} clips, {rows * copies} frames, {segs} segments "
              f"(features of the {rows} source frames: {feat_s:.1f} s, {rows / feat_s:,.0f} frames/s)")
        times = {}
        for mode in ("exact", "fuzzy", "ranked"):
            t = technique("features", feature_set=set_name, mode=mode)
            t0 = time.perf_counter()
            prepared = t.prepare(entries)
            build = time.perf_counter() - t0
            times[mode], res = best_time(lambda: t.search(walk, prepared, top=10), args.repeat)
            extra = ""
            if mode == "ranked":
                plain, ref = best_time(lambda: t._search_plain(walk, entries, 10), 1)
                extra = f"   plain {1000 * plain:.0f} ms, {'identical' if same(res, ref) else 'DIFFERENT'}"
            print(f"  walk ({len(qd.positions)} rows) {mode:7s} {1000 * times[mode]:7.1f} ms per query"
                  f"   (index build {1000 * build:.0f} ms){extra}")
        print(f"  ratio ranked / exact {times['ranked'] / times['exact']:.0f}x, fuzzy / exact "
              f"{times['fuzzy'] / times['exact']:.1f}x")
        for weighting in ("segments", "frames"):
            t = technique("features", feature_set=set_name, weighting=weighting)
            prepared = t.prepare(entries)
            fast, slow, ok = [], [], 0
            for query in randoms:
                f, res = best_time(lambda: t.search(query, prepared, top=10), args.repeat)
                p, ref = best_time(lambda: t._search_plain(query, entries, 10), 1)
                fast.append(f)
                slow.append(p)
                ok += same(res, ref)
            fast, slow = np.array(fast) * 1000, np.array(slow) * 1000
            print(f"  {len(randoms)} random 2-s queries, ranked ({weighting}), top 10: pruned median "
                  f"{np.median(fast):.1f} ms (max {fast.max():.1f}), plain median {np.median(slow):.0f} ms, "
                  f"speed-up {np.median(slow / fast):.0f}x; identical to plain: {ok}/{len(randoms)}")


if __name__ == "__main__":
    sys.exit(main())
