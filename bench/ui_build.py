"""Does Build Index keep Blender responsive? And how long do Find Similar and Splice take?

Runs in the bpy module, on the shared CMU library, with a fresh cache per build:
* synchronous build (what ``blender -b`` does): the main thread is blocked for the whole build;
* worker-thread build (what the panel does): the main thread keeps ticking a 20 ms "UI" loop that
  also drains the progress queue like the bpy.app.timers function; the longest gap between ticks is
  what a user would feel as a freeze.
Then Find Similar (10 results placed on the NLA) and Splice through bpy.ops, first and repeated.

    .venv/bin/python bench/ui_build.py [--technique features] [--library PATH]
"""

import argparse
import os
import pathlib
import sys
import tempfile
import time

import bpy

ROOT = pathlib.Path(__file__).resolve().parents[1]


def data_dir():
    env = os.environ.get("MOTION_INDEX_DATA")
    return pathlib.Path(env) if env else ROOT.parent / "shared" / "cmu"


def fresh(library, cache, technique):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene.motion_index
    s.library_path, s.cache_path, s.technique = str(library), str(cache), technique
    return s


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--technique", default="features")
    ap.add_argument("--library", default=str(data_dir() / "asfamc"))
    args = ap.parse_args(argv)
    import motion_index
    from motion_index.operators import build_index
    motion_index.register()
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="mi_ui_bench_"))

    s = fresh(args.library, tmp / "sync", args.technique)
    t0 = time.perf_counter()
    bpy.ops.motion_index.build_index()
    sync = time.perf_counter() - t0
    clips = s.index_clips

    s = fresh(args.library, tmp / "thread", args.technique)
    t0 = time.perf_counter()
    bpy.ops.motion_index.build_index(threaded=True)
    last, worst, ticks = time.perf_counter(), 0.0, 0
    while build_index.is_building() or build_index._JOB is not None:
        build_index._poll_job()
        time.sleep(0.02)
        now = time.perf_counter()
        worst, last, ticks = max(worst, now - last), now, ticks + 1
    threaded = time.perf_counter() - t0
    if bpy.app.timers.is_registered(build_index._poll_job):
        bpy.app.timers.unregister(build_index._poll_job)

    print(f"Build Index, {clips} clips, technique {args.technique} (2-core machine, all cores):")
    print(f"  synchronous:   {sync:6.2f} s, main thread blocked {sync:6.2f} s")
    print(f"  worker thread: {threaded:6.2f} s, longest main-thread gap {1000 * worst:6.1f} ms over {ticks} ticks"
          f" (ratio blocked/gap {sync / max(worst, 1e-9):,.0f}x)")

    # find similar + splice through the operators
    amc = pathlib.Path(args.library) / "35" / "35_01.amc"
    from motion_index.io_amc import find_asf
    from motion_index.operators.importer import import_clips
    arm, _ = import_clips(bpy.context, find_asf(str(amc)), [str(amc)], set_scene_fps=True)  # as the operator
    s.query_source, s.top_k = "ACTION", 10
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        bpy.ops.motion_index.search()
        times.append(time.perf_counter() - t0)
    s.splice_target = arm
    bpy.context.scene.frame_set(200)
    t0 = time.perf_counter()
    bpy.ops.motion_index.splice(index=0)
    splice = time.perf_counter() - t0
    print(f"Find Similar (35_01, 358 frames, top 10 placed on the NLA): first {times[0]:.2f} s "
          f"(imports the 10 clips), again {times[1]:.2f} s (actions reused)")
    print(f"Splice with root alignment: {1000 * splice:.0f} ms")
    motion_index.unregister()


if __name__ == "__main__":
    sys.exit(main())
