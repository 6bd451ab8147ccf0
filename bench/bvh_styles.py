"""Content search across styles on a labelled BVH set (file names ``dataset-2_<content>_<style>_<n>.bvh``,
as Bandai Namco's dataset 2 in ../shared/cmu/bvh-other/bandai2): for each clip as the query (whole
clip, its own clip left out), is the best other clip of the same content class?

    python bench/bvh_styles.py [--library ../shared/cmu/bvh-other/bandai2] [--cache DIR]
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from motion_index.indexers import load_all, technique  # noqa: E402
from motion_index.indexers.library.index import LibraryIndex  # noqa: E402

TECHNIQUES = ["pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"]


def content(clip):
    return clip.split("_")[1]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", default="../shared/cmu/bvh-other/bandai2")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    load_all()
    index = LibraryIndex(args.library, cache=args.cache)
    clips = sorted(index.clips())
    print("technique", "top-1 same content", "mean AP", sep="\t")
    for name in TECHNIQUES:
        tech = technique(name)
        hits, aps = 0, []
        for clip in clips:
            ranked = [m.clip for m in index.search(clip, tech, top=None, workers=args.workers) if m.clip != clip]
            rel = [content(c) == content(clip) for c in ranked]
            hits += rel[0]
            found, precisions = 0, []
            for k, r in enumerate(rel, start=1):
                if r:
                    found += 1
                    precisions.append(found / k)
            aps.append(sum(precisions) / max(1, sum(rel)))
        print(name, f"{hits}/{len(clips)}", f"{sum(aps) / len(aps):.3f}", sep="\t")


if __name__ == "__main__":
    main()
