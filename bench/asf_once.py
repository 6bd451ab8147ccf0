"""A library of many small clips of one subject: the build with each ASF parsed once
(``asf.read_asf_memo``) against the same build parsing the ASF again for every clip (the reading
before the memo, put back for the run), side by side, with the ASF parses counted and timed. The
library is ``--clips`` windows of ``--frames`` frames cut from one CMU AMC, beside its one ASF.
Builds are serial (workers 1) so that every parse is counted. The cache's commits wait for the disk
(fsync), which can hide the CPU saved: the CPU time is printed too, and ``TMPDIR=/dev/shm`` leaves
the waits out.

    PYTHONPATH=<folder holding motion_index> .venv/bin/python bench/asf_once.py [--clips 2000]
        [--frames 60] [--source 35_01] [--technique dtw_3d]
"""

import argparse
import os
import pathlib
import shutil
import tempfile
import time

import numpy as np

from motion_index.indexers import load_all, technique
from motion_index.indexers.library import index as index_module
from motion_index.indexers.library.index import LibraryIndex
from motion_index.io_amc import asf as asf_module

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cut_library(amc, asf, folder, clips, frames):
    """``clips`` AMCs of ``frames`` frames each (windows of ``amc`` at different starts, numbered
    from 1) and ``asf`` in ``folder``; returns their count."""
    lines = amc.read_bytes().splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.strip().isdigit()]
    header, bodies = lines[:starts[0]], []
    for k, s in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else len(lines)
        bodies.append(lines[s + 1:end])
    if len(bodies) <= frames:
        raise SystemExit(f"{amc} has {len(bodies)} frames, fewer than --frames {frames}")
    folder.mkdir(parents=True)
    shutil.copyfile(asf, folder / asf.name)
    stem = asf.stem
    for c in range(clips):
        first = (c * 7) % (len(bodies) - frames)
        out = list(header)
        for n, body in enumerate(bodies[first:first + frames], start=1):
            out.append(b"%d\r\n" % n)
            out += body
        (folder / f"{stem}_c{c:05d}.amc").write_bytes(b"".join(out))
    return clips


class Counted:
    """``asf.parse_asf`` counted and timed (calls in this process)."""

    def __init__(self):
        self.calls, self.seconds, self.real = 0, 0.0, asf_module.parse_asf

    def __call__(self, data, path="<text>"):
        t0 = time.perf_counter()
        try:
            return self.real(data, path)
        finally:
            self.calls += 1
            self.seconds += time.perf_counter() - t0


def build(lib, cache, tech, per_clip):
    """(seconds, CPU seconds, report, parses, parse seconds, index) of a first build; ``per_clip``
    reads the ASF for every clip as before the memo."""
    counted = Counted()
    asf_module.parse_asf = counted
    asf_module._memo.clear()
    saved = index_module.read_asf_memo
    if per_clip:
        index_module.read_asf_memo = asf_module.read_asf
    try:
        index = LibraryIndex(lib, cache=cache)
        t0, c0 = time.perf_counter(), time.process_time()
        report = index.update([tech], workers=1)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        index_module.read_asf_memo = saved
        asf_module.parse_asf = counted.real
    return seconds, cpu, report, counted.calls, counted.seconds, index


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clips", type=int, default=2000)
    p.add_argument("--frames", type=int, default=60, help="file frames per clip (120 per second in CMU)")
    p.add_argument("--source", default="35_01", help="the CMU clip the windows are cut from")
    p.add_argument("--technique", default="dtw_3d")
    p.add_argument("--data", default=os.environ.get("MOTION_INDEX_DATA", str(ROOT.parent / "shared" / "cmu")))
    args = p.parse_args()
    load_all()
    tech = technique(args.technique)
    subject = args.source.split("_")[0]
    src = pathlib.Path(args.data) / "asfamc" / subject
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        n = cut_library(src / f"{args.source}.amc", src / f"{subject}.asf", tmp / "lib" / subject,
                        args.clips, args.frames)
        print(f"{n} clips of {args.frames} frames cut from {args.source}, one ASF ({subject}.asf), "
              f"technique {tech.name}, workers 1, {os.cpu_count()} cores")
        rows = {}
        for label, per_clip in (("ASF parsed per clip (before)", True), ("ASF parsed once (memo)", False)):
            rows[label] = build(tmp / "lib", tmp / f"cache_{int(per_clip)}", tech, per_clip)
            seconds, cpu, report, calls, parse_s, _ = rows[label]
            assert len(report.computed) == n and not report.skipped, report.skipped[:3]
            print(f"{label:<30} build {seconds:7.2f} s (CPU {cpu:7.2f} s)   ASF parses {calls:5d} in "
                  f"{parse_s:6.2f} s ({100 * parse_s / seconds:4.1f} % of the build)")
        (before, before_cpu, *_, old_index), (after, after_cpu, *_, new_index) = rows.values()
        print(f"{'ratio before/after':<30} build {before / after:7.2f} x (CPU {before_cpu / after_cpu:7.2f} x)   "
              f"saved {before - after:.2f} s (CPU {before_cpu - after_cpu:.2f} s, "
              f"{1000 * (before_cpu - after_cpu) / n:.2f} ms per clip)")
        old = {e.clip: e for e in old_index.entries(tech, update=False)}
        new = {e.clip: e for e in new_index.entries(tech, update=False)}
        same = old.keys() == new.keys() and all(
            e.content == old[c].content and np.array_equal(e.frame_map, old[c].frame_map)
            and e.features.keys() == old[c].features.keys()
            and all(np.array_equal(e.features[k], old[c].features[k]) for k in e.features)
            for c, e in new.items())
        print(f"{'same cache contents':<30} {'yes' if same else 'NO'} ({len(new)} entries compared)")
        old_index.close()
        new_index.close()


if __name__ == "__main__":
    main()
