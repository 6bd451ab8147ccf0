"""Retrieval on another lab's clips nobody tuned on: the Bandai Namco BVH clips of
``../shared/cmu/bvh-other/bandai2`` (20 clips, two styles of each of 10 content classes, a
22-joint skeleton, 30 frames/s).

    python bench/other_lab.py [--techniques "dtw_3d;dtw_3d/hub=0;dtw_quat;features"] [--cache DIR]

The class is the file name's second field (``walk``, ``run``, ``wave-left-hand``, ...). Every clip
is a whole-clip query over the other 19, which hold one relevant clip (the other style), so the
AP of a query is 1 / the rank of that clip in the technique's own order (best first). Prints the
mean of that (the mean reciprocal rank) and how often the other style comes first, per technique.
"""

import argparse
import os
import pathlib
import sys
import tempfile

from motion_index.indexers import technique
from motion_index.indexers.evaluation.heldout import parse_label
from motion_index.indexers.library.index import LibraryIndex

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))


def content_class(clip):
    return clip.split("_")[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", default=str(DATA / "bvh-other" / "bandai2"))
    ap.add_argument("--techniques", default="dtw_3d;dtw_3d/hub=0;dtw_quat;features")
    ap.add_argument("--cache", default=None, help="feature cache folder (default: a temporary one)")
    args = ap.parse_args(argv)
    cache = args.cache or tempfile.mkdtemp(prefix="motion_index_other_lab_")
    index = LibraryIndex(args.library, cache=cache)
    clips = sorted(index.clips())
    print(f"{len(clips)} clips of {len({content_class(c) for c in clips})} classes in {args.library}")
    for label in filter(None, args.techniques.split(";")):
        name, params = parse_label(label)
        tech = technique(name, **params)
        index.update([tech])
        entries = index.entries(tech, update=False)
        rr, first = [], 0
        for c in clips:
            order = [m.clip for m in index.search(c, tech, top=None, entries=entries) if m.clip != c]
            ranks = [i + 1 for i, o in enumerate(order) if content_class(o) == content_class(c)]
            if ranks:
                rr.append(1.0 / ranks[0])
                first += ranks[0] == 1
        print(f"{label:24s} mean reciprocal rank {sum(rr) / len(rr):.3f}, other style first {first}/{len(rr)}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
