"""The on-disk library index at the scale of the CMU database: build, unchanged re-run, one clip
edited. The library is the shared clips linked ``--copies`` times into sub-folders (hard links: no
extra disk; each copy is indexed as its own clip), so ``--copies 28`` gives about a million frames
at 30 frames/s, close to the whole CMU database.

    .venv/bin/python bench/library_scale.py [--copies 28] [--technique all] [--workers 2]
"""

import argparse
import os
import pathlib
import tempfile
import time

from motion_index.indexers import TECHNIQUES, load_all, technique
from motion_index.indexers.library.index import LibraryIndex

ROOT = pathlib.Path(__file__).resolve().parents[1]


def link_library(src, dst, copies):
    count = 0
    for k in range(copies):
        for amc in sorted(src.rglob("*.amc")):
            subject = amc.parent.name
            folder = dst / f"copy{k:02d}" / subject
            folder.mkdir(parents=True, exist_ok=True)
            asf = folder / f"{subject}.asf"
            if not asf.exists():
                os.link(amc.parent / f"{subject}.asf", asf)
            # a distinct clip id per copy: 35_01 -> 35_01c03 keeps the CMU subject prefix
            os.link(amc, folder / f"{amc.stem}c{k:02d}.amc")
            count += 1
    return count


def timed(label, fn):
    t0 = time.perf_counter()
    report = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<36} {dt:9.2f} s   computed {len(report.computed):5d}  reused {report.reused:6d}  "
          f"skipped {len(report.skipped)}")
    return report


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--copies", type=int, default=28)
    p.add_argument("--technique", default="all")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--data", default=os.environ.get("MOTION_INDEX_DATA", str(ROOT.parent / "shared" / "cmu")))
    args = p.parse_args()
    load_all()
    names = sorted(TECHNIQUES) if args.technique == "all" else args.technique.split(",")
    techs = [technique(n) for n in names]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        clips = link_library(pathlib.Path(args.data) / "asfamc", tmp / "lib", args.copies)
        print(f"{clips} clips ({args.copies} copies of the shared library), techniques {', '.join(names)}, "
              f"{args.workers} workers")
        index = LibraryIndex(tmp / "lib", cache=tmp / "cache")
        first = timed("first build", lambda: index.update(techs, workers=args.workers))
        entries = index.entries(techs[0], update=False)
        frames = sum(len(e.frame_map) for e in entries)
        print(f"{'frames at 30 frames/s':<36} {frames:9,d}   ({frames / first.seconds:,.0f} frames/s built)"
              if hasattr(first, "seconds") else f"{'frames at 30 frames/s':<36} {frames:9,d}")
        timed("second run, nothing changed", lambda: LibraryIndex(tmp / "lib", cache=tmp / "cache").update(techs))
        target = sorted((tmp / "lib").rglob("135_02c00.amc"))[0]  # the longest clip
        data = target.read_bytes()
        target.unlink()  # break the hard link so only this path changes
        target.write_bytes(b"# edited\n" + data)
        timed("one clip edited (5,202 frames)", lambda: LibraryIndex(tmp / "lib", cache=tmp / "cache").update(techs))


if __name__ == "__main__":
    main()
