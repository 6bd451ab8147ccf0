"""Search at scale: a library of >= 1,000,000 frames at 30 frames/s built from the shared clips.

The library is made in memory from MotionData arrays (no AMC files written): the 95 shared clips
at 30 frames/s are copied over and over, each copy time-warped by a random factor between 0.8 and
1.25 (linear interpolation of positions, normalised linear interpolation of quaternions), every
second round mirrored left to right (x -> -x, left and right joints swapped), turned about the
vertical by a random angle and moved on the ground, with a little noise (5 mm on positions,
0.005 on quaternion components). Every technique present (indexers.technique) runs in its own
subprocess so that its peak memory (ru_maxrss) is its own; a missing technique is reported, not
fatal. Then the same subsequence DTW (squared Euclidean local cost on the same features, open
begin and end, clip by clip) runs with our row method, tslearn and dtaidistance (benchmark-only
dependencies: `make bench-deps`), and their costs are compared.

    .venv/bin/python bench/scale.py                  # 1,000,000 frames, a few minutes
    .venv/bin/python bench/scale.py --frames 100000  # smoke test
"""

import argparse
import ast
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from motion_index.io_amc.clip import load_clip
from motion_index.indexers import technique, Query
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import MotionData, motion_data
from motion_index.indexers.dtw.dtw_quat import mirror_names
from motion_index.io_amc.rotations import quat_multiply

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))
TECHNIQUES = ("pca_svd", "ppca", "features", "dtw_quat", "dtw_3d")
QUERY_FRAMES = 60


# ---------------------------------------------------------------------------- library

def source_clips():
    paths = sorted((DATA / "asfamc").glob("*/*.amc"))
    return [motion_data(load_clip(p)) for p in paths]


def _lerp_rows(a, t):
    i = np.minimum(np.floor(t).astype(int), len(a) - 2) if len(a) > 1 else np.zeros(len(t), int)
    f = (t - i).reshape((-1,) + (1,) * (a.ndim - 1))
    if len(a) == 1:
        return np.repeat(a, len(t), axis=0)
    return a[i] * (1 - f) + a[i + 1] * f


def _zquat(angle):
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def variant(md, copy, rng):
    """One copy of a clip: time warp, mirror on odd rounds, turn, shift, noise."""
    factor = rng.uniform(0.8, 1.25)
    n = max(2, int(round(len(md.positions) * factor)))
    t = np.linspace(0, len(md.positions) - 1, n)
    pos = _lerp_rows(md.positions, t)
    world = _lerp_rows(md.world, t)
    local = _lerp_rows(md.local, t)
    names = md.joint_names
    if copy % 2 == 1:
        swap = mirror_names(names)
        pos = pos[:, swap] * np.array([-1.0, 1.0, 1.0])
        world = world[:, swap] * np.array([1.0, 1.0, -1.0, -1.0])
        local = local[:, swap] * np.array([1.0, 1.0, -1.0, -1.0])
    angle = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    pos = pos @ R.T + np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
    world = quat_multiply(_zquat(angle)[None, None], world)
    pos = pos + rng.normal(scale=0.005, size=pos.shape)
    world = world + rng.normal(scale=0.005, size=world.shape)
    local = local + rng.normal(scale=0.005, size=local.shape)
    world /= np.linalg.norm(world, axis=-1, keepdims=True)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    frame_map = np.arange(1, n + 1)
    return MotionData(names, pos, world, local, 30.0, frame_map, md.rest_offsets, f"{md.name}~{copy}", md.parents)


def library(sources, frames, seed=0, recipes=None):
    """Yield (name, MotionData) copies until ``frames`` frames (deterministic for a seed).
    ``recipes`` (a dict) gets, per copy, what :func:`remake` needs to make it again."""
    rng = np.random.default_rng(seed)
    total, copy = 0, 0
    while total < frames:
        for md in sources:
            if recipes is not None:
                recipes[f"{md.name}~{copy}"] = (md, copy, rng.bit_generator.state)
            v = variant(md, copy, rng)
            total += len(v.positions)
            yield v
            if total >= frames:
                break
        copy += 1


def remake(recipe):
    """The copy a :func:`library` recipe stands for, made again (so none is kept in memory)."""
    md, copy, state = recipe
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    if isinstance(md, list):  # a spliced clip: md holds the sources
        return spliced_clip(md, copy, rng)
    return variant(md, copy, rng)


def _piece(md, rng):
    """A random 1-8 s piece of a clip (all of it when shorter), as MotionData."""
    n = len(md.positions)
    length = min(n, int(rng.integers(30, 241)))
    a = int(rng.integers(0, n - length + 1))
    sl = slice(a, a + length)
    return MotionData(md.joint_names, md.positions[sl], md.world[sl], md.local[sl], 30.0,
                      np.arange(1, length + 1), md.rest_offsets, md.name, md.parents)


def spliced_clip(sources, number, rng):
    """A clip of 3 to 6 random pieces of different source clips (each time-warped, mirrored or
    not, turned, shifted, with noise, as :func:`variant`), joined end to end."""
    picks = rng.choice(len(sources), size=int(rng.integers(3, 7)), replace=False)
    parts = [variant(_piece(sources[i], rng), int(rng.integers(2)), rng) for i in picks]
    pos = np.concatenate([p.positions for p in parts])
    n = len(pos)
    return MotionData(parts[0].joint_names, pos, np.concatenate([p.world for p in parts]),
                      np.concatenate([p.local for p in parts]), 30.0, np.arange(1, n + 1),
                      parts[0].rest_offsets, f"splice~{number}", parts[0].parents)


def spliced_library(sources, frames, seed=0, recipes=None):
    """Yield spliced clips (:func:`spliced_clip`) until ``frames`` frames: no clip is a near-copy
    of another, unlike :func:`library`. Only sources with the joints of the first are used (the
    joint lists and hierarchies of CMU subjects agree)."""
    rng = np.random.default_rng(seed)
    names = sources[0].joint_names
    same = [m for m in sources if m.joint_names == names and m.parents == sources[0].parents]
    total, number = 0, 0
    while total < frames:
        if recipes is not None:
            recipes[f"splice~{number}"] = (same, number, rng.bit_generator.state)
        v = spliced_clip(same, number, rng)
        total += len(v.positions)
        number += 1
        yield v


def queries(sources, count, seed=1):
    """``count`` 2-second segments (60 frames at 30 frames/s) of the original clips."""
    rng = np.random.default_rng(seed)
    long = [m for m in sources if len(m.positions) >= QUERY_FRAMES + 10]
    out = []
    for _ in range(count):
        md = long[rng.integers(len(long))]
        start = int(rng.integers(0, len(md.positions) - QUERY_FRAMES))
        sl = slice(start, start + QUERY_FRAMES)
        out.append(MotionData(md.joint_names, md.positions[sl], md.world[sl], md.local[sl], 30.0,
                              md.frame_map[sl], md.rest_offsets, md.name, md.parents))
    return out


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ---------------------------------------------------------------------------- one technique

def run_technique(name, frames, nq, check, params=None, kind="copies", warm=False):
    try:
        tech = technique(name, **(params or {}))
    except ValueError as e:
        return {"name": name, "missing": str(e)}
    sources = source_clips()
    base_mb = peak_mb()
    entries, nframes, build, recipes = [], 0, 0.0, {}
    make = spliced_library if kind == "spliced" else library
    for md in make(sources, frames, recipes=recipes):
        t0 = time.perf_counter()                  # only the technique's own work is timed
        feats = tech.features(md)
        build += time.perf_counter() - t0
        entries.append(Entry(md.name, "", feats, md.frame_map, len(md.frame_map)))
        nframes += len(md.frame_map)
    t1 = time.perf_counter()
    # the motion source (fusion's feedback query): the copy made again, not read from a file
    prepared = tech.prepare(entries, motion=lambda entry, start, end, fps: remake(recipes[entry.clip]).segment(start, end))
    prep = time.perf_counter() - t1
    warm_s = None
    if warm and hasattr(tech, "warm"):  # every clip's search values computed before the queries
        t = time.perf_counter()
        tech.warm(prepared)
        warm_s = time.perf_counter() - t
    qs = queries(sources, nq)
    times, exact, tops, plain_s = [], None, [], None
    for k, q in enumerate(qs):
        t = time.perf_counter()
        res = tech.search(Query(q, q.name), prepared, top=10)
        times.append(time.perf_counter() - t)
        tops.append([(m.clip, round(float(m.score), 6)) for m in res])
        if check and k == 0 and hasattr(tech, "_search_plain"):
            t = time.perf_counter()
            ref = tech._search_plain(Query(q, q.name), entries, 10, None)
            plain_s = time.perf_counter() - t
            exact = ([m.clip for m in ref] == [m.clip for m in res]
                     and all(abs(a.score - b.score) <= 1e-9 * max(1.0, abs(b.score)) for a, b in zip(res, ref)))
    again = []  # the same queries once more: what a session's later queries meet (values kept)
    for q in qs:
        t = time.perf_counter()
        tech.search(Query(q, q.name), prepared, top=10)
        again.append(time.perf_counter() - t)
    return {"name": name, "frames": nframes, "clips": len(entries), "build_s": build, "prepare_s": prep,
            "fps": nframes / (build + prep), "peak_mb": peak_mb(), "base_mb": base_mb,
            "query_median_s": statistics.median(times), "query_times": times, "exact": exact,
            "again_median_s": statistics.median(again), "again_max_s": max(again), "warm_s": warm_s,
            "top_first": tops[0][:3], "plain_s": plain_s, "library": kind}


# ---------------------------------------------------------------------------- same DTW, three ways

def euclid_features(md):
    """Per-frame features for the shared comparison: the dtw_3d joints relative to the root's
    ground position, float32 (heights kept)."""
    from motion_index.indexers.dtw.dtw_3d import CLOUD_JOINTS
    idx = [md.joint_names.index(j) for j in CLOUD_JOINTS]
    p = md.positions[:, idx].copy()
    p[:, :, :2] -= md.positions[:, :1, :2]
    p[:, :, 2] -= 1.0
    return p.reshape(len(p), -1).astype(np.float32)


def run_compare(frames, nq, skip):
    from scipy.spatial.distance import cdist
    from motion_index.indexers import dtw as D
    sources = source_clips()
    feats = [euclid_features(md) for md in library(sources, frames)]
    nframes = sum(len(f) for f in feats)
    qs = [euclid_features(q) for q in queries(sources, nq)]
    t = time.perf_counter()
    blocks = D.Blocks([len(f) for f in feats], lambda k: (feats[k], (feats[k].astype(np.float64) ** 2).sum(1, keepdims=True).astype(np.float32)))
    prep = time.perf_counter() - t
    xmax = max(float(b[3][1].max()) for b in blocks.blocks)
    rows = []
    for q in qs:
        n = len(q)
        qq = (q.astype(np.float64) ** 2).sum(1).astype(np.float32)[:, None]
        left = -2.0 * q

        def cost(ops, left=left, qq=qq):
            c = np.matmul(left, ops[0].T)
            c += qq
            c += ops[1].T
            return np.maximum(c, 0.0, out=c)

        slack = n * 16 * np.finfo(np.float32).eps * (float(qq.max()) + xmax)
        t = time.perf_counter()
        cand = D.subsequence_search(blocks, cost, n, top=10, slack=slack)
        exact = []
        q64 = q.astype(np.float64)
        for k in cand:                             # exact float64 costs of the candidates
            C = cdist(q64, feats[k].astype(np.float64), "sqeuclidean")
            exact.append((float(np.sqrt(D.accumulate(C, True)[-1].min())), k))
        exact.sort()
        ours = time.perf_counter() - t
        row = {"ours_s": ours, "ours_top": exact[:10]}
        if "tslearn" not in skip:
            try:
                from tslearn.metrics import dtw_subsequence_path
                t = time.perf_counter()
                res = sorted((float(dtw_subsequence_path(q64, f.astype(np.float64))[1]), k) for k, f in enumerate(feats))
                row["tslearn_s"] = time.perf_counter() - t
                row["tslearn_top"] = res[:10]
            except ImportError as e:
                row["tslearn_err"] = str(e)
        if "dtaidistance" not in skip:
            try:
                from dtaidistance.subsequence.dtw import subsequence_alignment
                t = time.perf_counter()
                # the raw matching function (best_match() adds a minimum match length)
                res = sorted((float(np.min(subsequence_alignment(q64, f.astype(np.float64), penalty=0.0, use_c=True)
                                           .matching_function()) * len(q64)), k) for k, f in enumerate(feats))
                row["dtai_s"] = time.perf_counter() - t
                row["dtai_top"] = res[:10]
            except ImportError as e:
                row["dtai_err"] = str(e)
        rows.append(row)
    return {"name": "compare", "frames": nframes, "clips": len(feats), "prepare_s": prep, "dims": int(qs[0].shape[1]),
            "rows": rows, "peak_mb": peak_mb()}


# ---------------------------------------------------------------------------- report

def child(args, what):
    cmd = [sys.executable, __file__, "--frames", str(args.frames), "--queries", str(args.queries),
           "--one", what] + (["--no-check"] if args.no_check else []) + (["--skip", args.skip] if args.skip else []) \
        + (["--compare-queries", str(args.compare_queries)]) + sum((["--params", p] for p in args.params), []) \
        + ["--library", args.library] + (["--warm"] if args.warm else [])
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"name": what, "error": f"timed out after {args.timeout} s"}
    for line in reversed(out.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    return {"name": what, "error": (out.stderr.strip().splitlines() or ["no output"])[-1]}


def same_top(a, b, rel=1e-6):
    return [k for _, k in a] == [k for _, k in b] and all(abs(x - y) <= rel * max(1.0, abs(y)) for (x, _), (y, _) in zip(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000, help="library size in frames at 30 frames/s")
    ap.add_argument("--queries", type=int, default=5, help="2-second queries per technique (median time)")
    ap.add_argument("--compare-queries", type=int, default=2, help="queries for the tslearn/dtaidistance comparison")
    ap.add_argument("--techniques", default=",".join(TECHNIQUES))
    ap.add_argument("--skip", default="", help="comma list among: compare, tslearn, dtaidistance")
    ap.add_argument("--no-check", action="store_true", help="skip the exactness check against the plain search")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds allowed per technique")
    ap.add_argument("--params", action="append", default=[],
                    help="technique parameters, e.g. dtw_3d:rho=0 (repeatable)")
    ap.add_argument("--library", choices=("copies", "spliced"), default="copies",
                    help="copies: 29 warped/mirrored/noisy copies of each clip; spliced: every clip 3-6 random "
                         "pieces of different clips, each warped, mirrored or not, turned, with noise")
    ap.add_argument("--warm", action="store_true",
                    help="compute every clip's search values before the queries (as `index` does) and time it")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    if args.one:
        if args.one == "compare":
            res = run_compare(args.frames, args.compare_queries, skip)
        else:
            params = {}
            for spec in args.params:
                tname, _, kv = spec.partition(":")
                if tname == args.one:
                    k, _, v = kv.partition("=")
                    try:
                        params[k] = ast.literal_eval(v)
                    except (ValueError, SyntaxError):
                        params[k] = v
            res = run_technique(args.one, args.frames, args.queries, not args.no_check, params, args.library,
                                args.warm)
        print(json.dumps(res))
        return 0

    how = ("3-6 random pieces of 1-8 s of different clips per library clip, each time-warped 0.8-1.25, "
           "mirrored or not, turned, shifted, noise" if args.library == "spliced" else
           "time warp 0.8-1.25, mirrored every other round, turned, shifted, noise")
    print(f"library ({args.library}): >= {args.frames:,} frames at 30 frames/s from the "
          f"{len(list((DATA / 'asfamc').glob('*/*.amc')))} shared clips ({how})")
    print(f"queries: {args.queries} x {QUERY_FRAMES} frames (2 s), top 10; one subprocess per technique")
    if args.params:
        print("parameters: " + ", ".join(args.params))
    print()
    hdr = (f"{'technique':10s} {'frames':>9s} {'clips':>6s} {'build s':>8s} {'frames/s':>10s} {'peak MB':>8s} "
           f"{'query s (median)':>17s} {'max':>6s} {'unpruned s':>10s} {'exact top 10':>13s}")
    print(hdr)
    print("-" * len(hdr))
    for name in args.techniques.split(","):
        r = child(args, name)
        if "missing" in r:
            print(f"{name:10s} not available ({r['missing'][:60]})")
            continue
        if "error" in r:
            print(f"{name:10s} failed: {r['error'][:100]}")
            continue
        ex = {None: "n/a", True: "yes", False: "NO"}[r["exact"]]
        print(f"{name[:10]:10s} {r['frames']:9,d} {r['clips']:6d} {r['build_s'] + r['prepare_s']:8.1f} {r['fps']:10,.0f} "
              f"{r['peak_mb']:8.0f} {r['query_median_s']:17.3f} {max(r['query_times']):6.3f} "
              f"{r['plain_s'] if r.get('plain_s') is not None else float('nan'):10.3f} {ex:>13s}")
        print(f"{'':10s} the same queries again (what the first ones computed per clip kept): median "
              f"{r['again_median_s']:.3f} s, max {r['again_max_s']:.3f} s")
        if r.get("warm_s") is not None:
            print(f"{'':10s} every clip's search values computed before the queries in {r['warm_s']:.1f} s")
        sys.stdout.flush()
    if "compare" in skip:
        return 0
    r = child(args, "compare")
    if "error" in r:
        print(f"\ncomparison failed: {r['error']}")
        return 1
    print(f"\nsame subsequence DTW (squared Euclidean local cost, {r['dims']} features per frame, open begin and "
          f"end, clip by clip), {r['frames']:,} frames in {r['clips']} clips; top 10; costs as sqrt(sum of squared "
          f"distances) as tslearn and dtaidistance report them")
    print(f"{'query':>5s} {'ours s':>8s} {'tslearn s':>10s} {'ratio':>7s} {'dtaidist. s':>12s} {'ratio':>7s} {'same top 10':>12s} {'max |cost diff|':>16s}")
    for i, row in enumerate(r["rows"]):
        ours = row["ours_s"]
        ts, da = row.get("tslearn_s"), row.get("dtai_s")
        same, diff = [], 0.0
        for key in ("tslearn_top", "dtai_top"):
            if key in row:
                same.append(same_top(row["ours_top"], [tuple(x) for x in row[key]]))
                diff = max(diff, max(abs(a[0] - b[0]) for a, b in zip(row["ours_top"], row[key])))
        print(f"{i + 1:5d} {ours:8.3f} {ts if ts else float('nan'):10.2f} {(ts or float('nan')) / ours:7.1f} "
              f"{da if da else float('nan'):12.2f} {(da or float('nan')) / ours:7.1f} {str(all(same)) if same else 'n/a':>12s} {diff:16.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
