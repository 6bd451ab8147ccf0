"""Reading BVH files: io_amc (parse, FK, canonical joints) against Blender's own BVH importer.

    python bench/bvh_read.py [--bvh ../shared/cmu/bvh] [--blender]

Prints per file the frames, joints and seconds of read_bvh, of canonical_motion (mapping, FK, units,
rotations) and, with --blender, of bpy.ops.import_anim.bvh (scale 0.01) on an empty scene.
"""

import argparse
import glob
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from motion_index.io_amc.bvh import read_bvh  # noqa: E402
from motion_index.io_amc.bvh_canonical import canonical_motion  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--bvh", default="../shared/cmu/bvh")
    ap.add_argument("--blender", action="store_true")
    args = ap.parse_args(argv)
    totals = [0.0, 0.0, 0.0]
    print("file", "frames", "joints", "read_s", "canonical_s", "blender_s", sep="\t")
    for path in sorted(glob.glob(os.path.join(args.bvh, "*.bvh"))):
        t0 = time.perf_counter()
        b = read_bvh(path)
        t1 = time.perf_counter()
        canonical_motion(b)
        t2 = time.perf_counter()
        blender = float("nan")
        if args.blender:
            import bpy
            bpy.ops.wm.read_factory_settings(use_empty=True)
            t3 = time.perf_counter()
            bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01)
            blender = time.perf_counter() - t3
            totals[2] += blender
        totals[0] += t1 - t0
        totals[1] += t2 - t1
        print(os.path.basename(path), b.frame_count, len(b.joints), f"{t1 - t0:.4f}", f"{t2 - t1:.4f}",
              f"{blender:.4f}", sep="\t")
    print("total", "", "", *[f"{t:.3f}" for t in totals], sep="\t")


if __name__ == "__main__":
    main()
