"""Query time of the "features" technique over a large library, mode by mode, side by side.

The library is the 95 shared CMU clips' stored features repeated until it holds about --frames
feature rows (30 fps), so the segment statistics are real; every copy but the first has one bit
flipped in a --noise share of its segments so that copies do not tie. Prints the per-query time of exact
hits (eq. 3.1), fuzzy hits and the ranked DTW for the walk query, and their ratios.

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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "cmu"))
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--noise", type=float, default=0.2, help="share of segments with a flipped bit in each copy")
    args = ap.parse_args(argv)
    datas, classes, qdata, clips = load(pathlib.Path(args.data))
    q, qd = qdata[0]
    query = Query(qd, q["clip"], int(q["start_frame"]), int(q["end_frame"]), q["class"])
    for set_name in ("thesis19", "mueller39"):
        base = technique("features", feature_set=set_name)
        one = [Entry(n, "", base.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]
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
        print(f"{set_name}: {len(entries)} clips, {rows * copies} frames, {segs} segments; query {q['query']} "
              f"({len(qd.positions)} rows)")
        times = {}
        for mode in ("exact", "fuzzy", "ranked"):
            t = technique("features", feature_set=set_name, mode=mode)
            t0 = time.perf_counter()
            t.search(query, entries, top=10)  # builds the concatenated index once
            build = time.perf_counter() - t0
            best = np.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                t.search(query, entries, top=10)
                best = min(best, time.perf_counter() - t0)
            times[mode] = best
            print(f"  {mode:7s} {1000 * best:8.1f} ms per query   (first call with index build {1000 * build:.0f} ms)")
        print(f"  ratio ranked / exact {times['ranked'] / times['exact']:.0f}x, fuzzy / exact "
              f"{times['fuzzy'] / times['exact']:.1f}x")


if __name__ == "__main__":
    sys.exit(main())
