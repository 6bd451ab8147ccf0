"""Parse and forward-kinematics time per clip on the shared library (io_amc only, no Blender).

    .venv/bin/python bench/parse.py [LIBRARY]
"""

import glob
import os
import pathlib
import sys
import time


from motion_index.io_amc import clip_from_motion, find_asf, read_amc, read_asf


def main():
    root = pathlib.Path(__file__).resolve().parents[1]
    library = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("MOTION_INDEX_DATA", str(root.parent / "shared" / "cmu"))
    paths = sorted(glob.glob(os.path.join(library, "**", "*.amc"), recursive=True))
    paths = [p for p in paths if "broken" not in p]
    if not paths:
        sys.exit(f"no AMC files under {library}")
    rows = []
    for path in paths:
        skel = read_asf(find_asf(path))
        t0 = time.perf_counter()
        motion = read_amc(path, skel)
        t1 = time.perf_counter()
        clip = clip_from_motion(skel, motion)
        clip.positions()
        t2 = time.perf_counter()
        rows.append((os.path.basename(path), motion.frame_count, t1 - t0, t2 - t1))
    rows.sort(key=lambda r: -r[1])
    print(f"{'clip':<24}{'frames':>8}{'parse s':>10}{'FK s':>9}{'us/frame':>10}")
    for name, frames, parse, fk in rows[:5]:
        print(f"{name:<24}{frames:>8}{parse:>10.3f}{fk:>9.3f}{1e6 * (parse + fk) / frames:>10.1f}")
    frames = sum(r[1] for r in rows)
    parse = sum(r[2] for r in rows)
    fk = sum(r[3] for r in rows)
    print(f"{'all ' + str(len(rows)) + ' clips':<24}{frames:>8}{parse:>10.3f}{fk:>9.3f}{1e6 * (parse + fk) / frames:>10.1f}")


if __name__ == "__main__":
    main()
