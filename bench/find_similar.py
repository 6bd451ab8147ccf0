"""Seconds per Find Similar on the shared clips: every labelled clip as a whole-clip query (a strip
picked in the panel), top 10 + the query's own clip, through ``LibraryIndex.search`` as the
panel's operator runs it (entries loaded once, as the panel keeps them).

    nice .venv/bin/python bench/find_similar.py                       # dtw_3d (the panel default)
    nice .venv/bin/python bench/find_similar.py --technique fusion

Prints the median, 90th percentile and maximum seconds, and the slowest clips with their length,
for two passes over the clips: in the first, each search also measures the reference statistics and
hubness of the candidates it meets for the first time (dtw_3d's two-way scores; kept for the session
and beside the feature cache for later sessions), in the second every clip has them. ``--forget``
first removes the stored values (a library's first session); without it a later session reads them.
"""

import argparse
import os
import pathlib
import statistics
import sys
import time

import numpy as np

from motion_index.indexers import technique
from motion_index.indexers.library import search_state
from motion_index.indexers.library.index import LibraryIndex

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--technique", default="dtw_3d")
    ap.add_argument("--cache", default="/tmp/motion_index_features")
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--forget", action="store_true", help="remove the stored two-way values first")
    args = ap.parse_args(argv)
    index = LibraryIndex(str(DATA / "asfamc"), cache=args.cache, labels=str(DATA / "labels.tsv"))
    tech = technique(args.technique)
    index.update([tech])
    entries = index.entries(tech, update=False)
    state = getattr(index.prepare(tech, entries).state, "two_way", None)
    if state is not None and args.forget:
        folder = os.path.join(index.cache_dir, search_state.FOLDER)
        for name in os.listdir(folder) if os.path.isdir(folder) else []:
            if name.startswith(search_state.PREFIX):
                os.unlink(os.path.join(folder, name))
        index = LibraryIndex(str(DATA / "asfamc"), cache=args.cache, labels=str(DATA / "labels.tsv"))
        entries = index.entries(tech, update=False)
        state = index.prepare(tech, entries).state.two_way
    if state is not None:
        print(f"stored two-way values read for {int(np.isfinite(state.hub).sum())} of {len(entries)} clips")
    for run in ("first pass", "second pass"):
        rows = []
        for clip in sorted(index.clips()):
            q = index.query(clip)
            t0 = time.perf_counter()
            got = index.search(q, tech, top=args.top + 1, entries=entries)
            rows.append((time.perf_counter() - t0, clip, q.data.frame_count, len(got)))
        secs = sorted(r[0] for r in rows)
        p90 = secs[int(0.9 * (len(secs) - 1))]
        print(f"{args.technique}, {run}: {len(rows)} whole-clip queries over {len(entries)} clips, top {args.top}: "
              f"median {statistics.median(secs):.3f} s, 90th percentile {p90:.3f} s, max {secs[-1]:.3f} s; "
              f"{sum(1 for s in secs if s < 1.0)} under 1 s")
        for s, clip, n, _ in sorted(rows, reverse=True)[:3]:
            print(f"  {clip:8s} {n:5d} rows at 30 frames/s  {s:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
