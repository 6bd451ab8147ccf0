"""Library index timings: first build serial vs parallel, an unchanged second run, a touched clip,
an edited clip, a removed clip. Works on a temporary copy of the shared library.

    .venv/bin/python bench/library_cache.py [--technique dtw_3d] [--clips 95]
"""

import argparse
import os
import pathlib
import shutil
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT.parent))

from motion_index.indexers import technique  # noqa: E402
from motion_index.indexers.library.index import LibraryIndex  # noqa: E402


def copy_library(src, dst, limit):
    amcs = sorted(src.rglob("*.amc"))[:limit]
    for amc in amcs:
        rel = amc.relative_to(src)
        (dst / rel.parent).mkdir(parents=True, exist_ok=True)
        asf = amc.parent / f"{rel.parent.name}.asf"
        if not (dst / rel.parent / asf.name).exists():
            shutil.copyfile(asf, dst / rel.parent / asf.name)
        shutil.copyfile(amc, dst / rel)
    return len(amcs)


def timed(label, fn):
    t0 = time.perf_counter()
    report = fn()
    dt = time.perf_counter() - t0
    print(f"{label:<34} {dt:8.3f} s   computed {len(report.computed):3d}  reused {report.reused:4d}  "
          f"removed {len(report.removed)}")
    return dt


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--technique", default="dtw_3d")
    p.add_argument("--clips", type=int, default=95)
    p.add_argument("--data", default=os.environ.get("MOTION_INDEX_DATA", str(ROOT.parent / "shared" / "cmu")))
    args = p.parse_args()
    tech = technique(args.technique)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        n = copy_library(pathlib.Path(args.data) / "asfamc", tmp / "lib", args.clips)
        print(f"{n} clips, technique {tech.name}, {os.cpu_count()} cores")
        serial = timed("first build, workers=1", lambda: LibraryIndex(tmp / "lib", cache=tmp / "c1").update([tech], workers=1))
        parallel = timed(f"first build, workers={os.cpu_count()}",
                         lambda: LibraryIndex(tmp / "lib", cache=tmp / "c2").update([tech]))
        print(f"{'parallel speed-up':<34} {serial / parallel:8.2f} x")
        timed("second run, nothing changed", lambda: LibraryIndex(tmp / "lib", cache=tmp / "c2").update([tech]))
        amc = sorted((tmp / "lib").rglob("*.amc"))[0]
        st = amc.stat()
        os.utime(amc, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        timed("one clip touched (same bytes)", lambda: LibraryIndex(tmp / "lib", cache=tmp / "c2").update([tech]))
        amc.write_bytes(b"# edited\n" + amc.read_bytes())
        timed("one clip edited", lambda: LibraryIndex(tmp / "lib", cache=tmp / "c2").update([tech]))
        amc.unlink()
        timed("one clip removed", lambda: LibraryIndex(tmp / "lib", cache=tmp / "c2").update([tech]))
        index = LibraryIndex(tmp / "lib", cache=tmp / "c2")
        t0 = time.perf_counter()
        entries = index.entries(tech, update=False)
        print(f"{'load all entries from the cache':<34} {time.perf_counter() - t0:8.3f} s   {len(entries)} entries")


if __name__ == "__main__":
    main()
