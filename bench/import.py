"""Import speed: ours (ASF/AMC -> armature + action) against Blender's own BVH importer on the
same clips (the shared BVH conversions of 07_01..07_11), per frame and bone, side by side.

    .venv/bin/python bench/import.py [--repeat N]

The longest shared clip, 135_02 (5202 frames), has no BVH: its figure is compared with the
07 clips' mean BVH figure per frame and bone. Goal: ours <= 0.3 x the BVH importer's time.
"""

import argparse
import contextlib
import io
import os
import pathlib
import sys
import time

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT.parent))


def data_dir():
    env = os.environ.get("MOTION_INDEX_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "cmu"


def best_of(repeat, run):
    """Smallest wall time of ``repeat`` runs of run() in a fresh empty file, and its result."""
    best, out = float("inf"), None
    for _ in range(repeat):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        t = time.perf_counter()
        out = run()
        best = min(best, time.perf_counter() - t)
    return best, out


def ours(asf, amc):
    from motion_index.operators import importer
    obj, (action,) = importer.import_clips(bpy.context, asf, [amc])
    return action["frame_count"], len(obj.data.bones)


def theirs(bvh):
    with contextlib.redirect_stdout(io.StringIO()):
        bpy.ops.import_anim.bvh(filepath=str(bvh))
    obj = bpy.context.object
    return int(obj.animation_data.action.frame_range[1]), len(obj.data.bones)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="best of N runs (default 3)")
    args = parser.parse_args(argv)
    cmu = data_dir()
    if not (cmu / "asfamc").is_dir():
        sys.exit(f"CMU data not found at {cmu} (set MOTION_INDEX_DATA; data from mocap.cs.cmu.edu)")
    print(f"bpy {bpy.app.version_string}; best of {args.repeat}; times in seconds, "
          "per f.b = seconds / (frames x bones), in microseconds")
    head = f"{'clip':8} {'frames':>6} {'bones':>5} {'ours s':>8} {'ours f.b':>9} " \
           f"{'BVH frames':>10} {'bones':>5} {'BVH s':>8} {'BVH f.b':>8} {'ratio':>6}"
    print(head)
    print("-" * len(head))
    subject = cmu / "asfamc" / "07"
    ratios, bvh_fb = [], []
    for trial in range(1, 12):
        name = f"07_{trial:02d}"
        t_ours, (frames, bones) = best_of(args.repeat, lambda: ours(subject / "07.asf", subject / f"{name}.amc"))
        t_bvh, (bframes, bbones) = best_of(args.repeat, lambda: theirs(cmu / "bvh" / f"{name}.bvh"))
        fb, bfb = t_ours / (frames * bones), t_bvh / (bframes * bbones)
        ratios.append(fb / bfb)
        bvh_fb.append(bfb)
        print(f"{name:8} {frames:6d} {bones:5d} {t_ours:8.3f} {fb * 1e6:9.3f} {bframes:10d} {bbones:5d} "
              f"{t_bvh:8.3f} {bfb * 1e6:8.3f} {fb / bfb:6.3f}")
    long = cmu / "asfamc" / "135"
    t_ours, (frames, bones) = best_of(args.repeat, lambda: ours(long / "135.asf", long / "135_02.amc"))
    fb = t_ours / (frames * bones)
    mean_bvh = sum(bvh_fb) / len(bvh_fb)
    print(f"{'135_02':8} {frames:6d} {bones:5d} {t_ours:8.3f} {fb * 1e6:9.3f} {'(no BVH: vs the 07 mean)':>33} "
          f"{mean_bvh * 1e6:8.3f} {fb / mean_bvh:6.3f}")
    print("-" * len(head))
    worst = max(ratios + [fb / mean_bvh])
    print(f"ratio ours/BVH per frame and bone: 07 mean {sum(ratios) / len(ratios):.3f}, "
          f"worst {worst:.3f} (goal <= 0.3: {'met' if worst <= 0.3 else 'NOT met'})")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
