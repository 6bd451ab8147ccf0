"""BVH queries against an AMC library: rank of each BVH file's AMC twin, per technique.

    python bench/bvh_twins.py [--library ../shared/cmu/asfamc] [--bvh ../shared/cmu/bvh] [--cache DIR]
                              [--techniques pca_svd,ppca | "dtw_3d;dtw_3d/two_way=0"] [--joints legs]

The library is the AMC folder, or a mixed folder of AMC and BVH clips; each ``NN_TT.bvh`` (and
``16_15_*.bvh``) is searched as a query path (whole clip) and the rank of the AMC clip ``NN_TT``
among the other clips (the query's own BVH clip left out) is printed, then the count ranked first
per technique.
"""

import argparse
import glob
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from motion_index.indexers import load_all, technique  # noqa: E402
from motion_index.indexers.evaluation.heldout import parse_label  # noqa: E402
from motion_index.indexers.library.index import LibraryIndex  # noqa: E402

TECHNIQUES = ["pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", default="../shared/cmu/asfamc")
    ap.add_argument("--bvh", default="../shared/cmu/bvh")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--techniques", default=",".join(TECHNIQUES),
                    help="comma list of techniques, or ';' list of labels with parameters "
                         "(dtw_3d/proportions=size;dtw_3d)")
    ap.add_argument("--joints", default=None, help="body part or bone list searched (default: all)")
    args = ap.parse_args(argv)
    load_all()
    index = LibraryIndex(args.library, cache=args.cache)
    files = sorted(glob.glob(os.path.join(args.bvh, "*.bvh")))
    techniques = args.techniques.split(";") if ";" in args.techniques else args.techniques.split(",")
    firsts = {t: 0 for t in techniques}
    print("query", *techniques, sep="\t")
    clips_now = index.clips()
    for path in files:
        stem = os.path.basename(path)[:5]
        # the AMC twin: the clip of that stem read from an .amc (qualified in a mixed library)
        twins = [c for c, f in clips_now.items() if c.rsplit("/", 1)[-1] == stem and f.path.lower().endswith(".amc")]
        if len(twins) != 1:
            continue
        twin = twins[0]
        own = {c for c, f in clips_now.items() if os.path.realpath(f.path) == os.path.realpath(path)}
        ranks = []
        for name in techniques:
            tech = technique(*parse_label(name)[:1], **parse_label(name)[1])
            matches = index.search(path, tech, top=None, joints=args.joints, workers=args.workers)
            clips = [m.clip for m in matches if m.clip not in own]  # a mixed library holds the query
            r = clips.index(twin) + 1 if twin in clips else None
            firsts[name] += r == 1
            ranks.append(str(r))
        print(os.path.basename(path), *ranks, sep="\t")
    print("ranked first", *[firsts[t] for t in techniques], sep="\t")


if __name__ == "__main__":
    main()
