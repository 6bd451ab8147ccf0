"""Seconds per Find Similar on the shared clips: every labelled clip as a whole-clip query (a strip
picked in the panel), top 10 + the query's own clip, through ``LibraryIndex.search`` as the
panel's operator runs it (entries loaded once, as the panel keeps them).

    nice .venv/bin/python bench/find_similar.py                       # dtw_3d (the panel default)
    nice .venv/bin/python bench/find_similar.py --technique fusion
    nice .venv/bin/python bench/find_similar.py --technique fusion --params members=dtw_3d   # dtw_3d + feedback

Prints the median, 90th percentile and maximum seconds, and the slowest clips with their length,
for two passes over the clips: in the first, each search also measures the reference statistics and
hubness of the candidates it meets for the first time (dtw_3d's two-way scores; kept for the session
and beside the feature cache for later sessions), in the second every clip has them. ``--forget``
first removes the stored values (a library's first session); without it a later session reads them.

``--compare-kept`` (dtw_3d, dtw_quat) times every query twice more, in alternating order: as shipped (the
query's limbs, ground and clouds computed once per search, ``dtw.per_search.one_search``) and with them
computed for each candidate clip again, the earlier behaviour; it prints both totals and their ratio.
``--compare-memo`` (dtw_3d, dtw_quat with two-way scores) does the same with the candidates' active
parts kept on the two-way state (as shipped, ``TwoWayState.active``; after the two passes it holds
every clip's) and with an empty memo for the search (every candidate's cut again, the earlier
behaviour; the session's memo is put back after it), and checks that both rank alike (clips,
scores, frames). ``--seconds S`` searches the
middle S seconds of every clip (a strip of the panel) instead of the whole clip, in every pass.

    nice .venv/bin/python bench/find_similar.py --compare-memo --seconds 2
"""

import argparse
import os
import pathlib
import statistics
import sys
import time
from collections import OrderedDict

import numpy as np

from motion_index.indexers import technique
from motion_index.indexers.library import search_state
from motion_index.indexers.library.index import LibraryIndex

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--technique", default="dtw_3d")
    ap.add_argument("--params", action="append", default=[], metavar="KEY=VALUE",
                    help="a parameter of the technique (repeatable), e.g. --params members=dtw_3d")
    ap.add_argument("--cache", default="/tmp/motion_index_features")
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--forget", action="store_true", help="remove the stored two-way values first")
    ap.add_argument("--compare-kept", action="store_true",
                    help="also time each query with its arrays kept per search and computed per candidate")
    ap.add_argument("--compare-memo", action="store_true",
                    help="also time each query with the candidates' active parts kept and dropped before each search")
    ap.add_argument("--seconds", type=float, default=0.0,
                    help="search the middle SECONDS of each clip (0: the whole clip)")
    args = ap.parse_args(argv)
    index = LibraryIndex(str(DATA / "asfamc"), cache=args.cache, labels=str(DATA / "labels.tsv"))
    tech = technique(args.technique, **dict(p.split("=", 1) for p in args.params))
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
            q = query_of(index, clip, args.seconds)
            t0 = time.perf_counter()
            got = index.search(q, tech, top=args.top + 1, entries=entries)
            rows.append((time.perf_counter() - t0, clip, q.data.frame_count, len(got)))
        secs = sorted(r[0] for r in rows)
        p90 = secs[int(0.9 * (len(secs) - 1))]
        kind = f"{args.seconds:g} s" if args.seconds else "whole-clip"
        print(f"{args.technique}, {run}: {len(rows)} {kind} queries over {len(entries)} clips, top {args.top}: "
              f"median {statistics.median(secs):.3f} s, 90th percentile {p90:.3f} s, max {secs[-1]:.3f} s; "
              f"{sum(1 for s in secs if s < 1.0)} under 1 s")
        for s, clip, n, _ in sorted(rows, reverse=True)[:3]:
            print(f"  {clip:8s} {n:5d} rows at 30 frames/s  {s:.3f} s")
    if args.compare_kept:
        compare_kept(index, tech, entries, args.top, args.seconds)
    if args.compare_memo:
        compare_memo(index, tech, entries, args.top, args.seconds)
    return 0


def query_of(index, clip, seconds):
    """The whole clip as a query, or its middle ``seconds`` (its file's frames)."""
    q = index.query(clip)
    if not seconds:
        return q
    fm, n = q.data.frame_map, q.data.frame_count
    per_second = (fm[-1] - fm[0]) * q.data.fps / max(1, n - 1)   # file frames a second (120 in CMU)
    m = int(round(seconds * per_second))
    a = max(1, (q.end - m) // 2)
    return index.query(f"{clip}:{a}-{min(q.end, a + m)}")


def compare_kept(index, tech, entries, top, seconds=0.0):
    """Seconds per search with the query's arrays kept for the search and computed per candidate
    (the DTW searches' one_search replaced by a scope that keeps nothing), alternating which runs first."""
    import contextlib
    from motion_index.indexers.dtw import technique as dtw_search
    kept = dtw_search.one_search
    secs = {True: [], False: []}
    try:
        for i, clip in enumerate(sorted(index.clips())):
            q = query_of(index, clip, seconds)
            for keep in ((True, False) if i % 2 else (False, True)):
                dtw_search.one_search = kept if keep else contextlib.nullcontext
                t0 = time.perf_counter()
                index.search(q, tech, top=top + 1, entries=entries)
                secs[keep].append(time.perf_counter() - t0)
    finally:
        dtw_search.one_search = kept
    a, b = sum(secs[True]), sum(secs[False])
    print(f"query arrays kept per search: {a:.2f} s in all, median {statistics.median(secs[True]):.3f} s; "
          f"computed per candidate: {b:.2f} s, median {statistics.median(secs[False]):.3f} s; ratio {b / a:.2f}")


def compare_memo(index, tech, entries, top, seconds=0.0):
    """Seconds per search with the candidates' active parts kept on the two-way state between
    searches and dropped before each (cut again for every candidate, the earlier behaviour),
    alternating which runs first; the two rankings must be identical."""
    state = getattr(index.prepare(tech, entries).state, "two_way", None)
    if state is None:
        print(f"{tech.name}: no two-way state, nothing kept")
        return
    secs = {True: [], False: []}
    same = True
    for i, clip in enumerate(sorted(index.clips())):
        q = query_of(index, clip, seconds)
        got = {}
        for keep in ((True, False) if i % 2 else (False, True)):
            if not keep:   # an empty memo for this search; the session's is put back after it
                kept, state._active, state._active_bytes = (state._active, state._active_bytes), OrderedDict(), 0
            t0 = time.perf_counter()
            got[keep] = [(m.clip, m.score, m.start, m.end) for m in index.search(q, tech, top=top + 1, entries=entries)]
            secs[keep].append(time.perf_counter() - t0)
            if not keep:
                state._active, state._active_bytes = kept
        same &= got[True] == got[False]
    a, b = sum(secs[True]), sum(secs[False])
    kind = f"{seconds:g} s strips" if seconds else "whole clips"
    print(f"{kind}: active parts kept: {a:.2f} s in all, median {statistics.median(secs[True]):.3f} s; "
          f"cut per search: {b:.2f} s, median {statistics.median(secs[False]):.3f} s; ratio {b / a:.3f} "
          f"(saved {100 * (b - a) / b:.1f}%); rankings identical: {same}; kept {len(state._active)} clips, "
          f"{state._active_bytes / 2 ** 20:.1f} MB")


if __name__ == "__main__":
    sys.exit(main())
