"""What the readers make of Acclaim files: for each .asf or .amc given (or found under a folder),
the skeleton found, its units, its size at those units and at Auto, its warnings, and for a motion
its frames and frame rate with where the rate came from.

    .venv/bin/python tools/acclaim_info.py ../shared/cmu/asfamc/35/35_01.amc
    .venv/bin/python tools/acclaim_info.py --sizes ../shared/cmu/asfamc     # one line per ASF, then the range
"""

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

from motion_index.io_amc import AcclaimError, find_asf, read_amc, read_asf  # noqa: E402
from motion_index.io_amc.frame_rate import clip_fps  # noqa: E402
from motion_index.io_amc.units import auto_scale, rest_height  # noqa: E402


def describe_skeleton(skeleton):
    size = rest_height(skeleton)
    auto, reading = auto_scale(skeleton)
    lines = [f"  skeleton {skeleton.path}: {len(skeleton.bones)} bones, {skeleton.units_text}, "
             f"angle {skeleton.angle}",
             f"  size at its units {size * skeleton.meters_per_unit:.3f} m; Auto reads it in {reading}: "
             f"{size * auto:.3f} m"]
    lines += [f"  warning {w}" for w in skeleton.warnings]
    return lines


def describe(path):
    try:
        if path.lower().endswith(".asf"):
            return [path] + describe_skeleton(read_asf(path))
        asf = find_asf(path)
        skeleton = read_asf(asf)
        motion = read_amc(path, skeleton)
        fps, source = clip_fps(skeleton, path)
        return [path, f"  {motion.frame_count} frames at {fps:g} frames/s ({source})"] + describe_skeleton(skeleton)
    except AcclaimError as e:
        return [path, f"  error {e}"]


def sizes(folder):
    rows = []
    for asf in sorted(pathlib.Path(folder).rglob("*.asf")):
        try:
            skeleton = read_asf(asf)
        except AcclaimError as e:
            print(f"{asf}: {e.reason}")
            continue
        auto, reading = auto_scale(skeleton)
        height = rest_height(skeleton)
        rows.append(height * skeleton.meters_per_unit)
        print(f"{asf.name:<16} {skeleton.units_text:<14} {height * skeleton.meters_per_unit:6.3f} m   "
              f"Auto: {reading} ({height * auto:.3f} m)")
    if rows:
        print(f"{len(rows)} skeletons, {min(rows):.3f}-{max(rows):.3f} m at their own units")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+")
    parser.add_argument("--sizes", action="store_true", help="one line per ASF under the folders")
    args = parser.parse_args(argv)
    for p in args.paths:
        if args.sizes:
            sizes(p)
        elif os.path.isdir(p):
            for f in sorted(pathlib.Path(p).rglob("*")):
                if f.suffix.lower() in (".asf", ".amc"):
                    print("\n".join(describe(str(f))))
        else:
            print("\n".join(describe(p)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
