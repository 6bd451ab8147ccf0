"""Speed (and, with --ap, ranking quality) of the pca_svd and ppca segmentations.

    .venv/bin/python bench/segmentation.py          # seconds per clip, fast vs naive full-SVD loop
    .venv/bin/python bench/segmentation.py --ap     # + mean average precision over queries.tsv
    .venv/bin/python bench/segmentation.py --scale 1000000   # build + query over 1M frames (both)

The naive versions are the thesis's loops written plainly (one full SVD per frame count i for PCA-SVD,
one SVD plus an explicit D x D inverse per model size for PPCA); they must give the same boundaries.
"""

import argparse
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from motion_index.indexers import Query, technique
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import MotionData, motion_data
from motion_index.indexers.segmentation.pca_svd import pca_svd_boundaries
from motion_index.indexers.segmentation.ppca import ppca_boundaries, valley_peak
from motion_index.indexers.segmentation.common import quaternion_frames, scale_frames
from motion_index.io_amc.clip import load_clip

HERE = pathlib.Path(__file__).resolve().parents[1]

SHORT = "03_03"  # walking on uneven terrain: long segments, where a full SVD per step costs most
DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", HERE.parent / "shared" / "cmu"))


def amc(clip):
    return DATA / "asfamc" / clip.split("_")[0] / f"{clip}.amc"


def _rank(frames, tau):
    s = np.linalg.svd(frames - frames.mean(axis=0), compute_uv=False) ** 2
    return int(np.argmax(np.cumsum(s) / s.sum() > tau) + 1)


def _svd_error(frames, r):
    s = np.linalg.svd(frames - frames.mean(axis=0), compute_uv=False)
    return float(np.sum(s[r:] ** 2))


def naive_pca_svd(x, k, tau, l, i0, k_sigma, warmup):
    bounds = [0]
    while True:
        y = x[bounds[-1]:]
        if len(y) < max(i0, k + l) + max(2, warmup) + 1:
            break
        r = _rank(y[:k], tau)
        e, ds, cut = {}, [], None
        for i in range(k, len(y) + 1):
            e[i] = _svd_error(y[:i], r)
            if i >= max(i0, k + l):
                d = e[i] - e[i - l]
                if len(ds) >= max(2, warmup) and d > np.mean(ds) + k_sigma * np.std(ds):
                    cut = i
                    break
                ds.append(d)
        if cut is None:
            break
        bounds.append(bounds[-1] + cut - 1)
    bounds.append(len(x))
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < k:
        del bounds[-2]
    return bounds


def naive_ppca(x, k, T, delta, tau, divisor=10.0):
    bounds = [0]
    d = x.shape[1]
    while True:
        y = x[bounds[-1]:]
        sizes = list(range(k, len(y) - T + 1, delta))
        if not sizes:
            break
        r = _rank(y[:k], tau)
        h = []
        for n in sizes:
            mean = y[:n].mean(axis=0)
            _, s, vt = np.linalg.svd(y[:n] - mean, full_matrices=True)
            s2 = np.zeros(d)
            s2[:len(s)] = s ** 2
            sigma2 = s2[r:].sum() / (d - r)
            w = vt[:r].T * np.sqrt(s2[:r] - sigma2)
            inv = np.linalg.inv((w @ w.T + sigma2 * np.eye(d)) / (n - 1))
            z = y[n:n + T] - mean
            h.append(np.mean(np.einsum("td,de,te->t", z, inv, z)))
        peak = valley_peak(np.array(h), divisor)
        if peak is None:
            break
        bounds.append(bounds[-1] + sizes[peak])
    bounds.append(len(x))
    return bounds


def timed(fn, *args, repeat=1):
    best = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(*args)
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    return out, best


def speed():
    fps = 30.0
    pk = dict(k=scale_frames(240, fps), l=scale_frames(60, fps), i0=scale_frames(300, fps), w=scale_frames(60, fps))
    qk = dict(k=scale_frames(150, fps), T=scale_frames(150, fps), delta=scale_frames(10, fps))
    clip = load_clip(amc("135_02"))
    long = motion_data(clip, fps)
    x, _ = quaternion_frames(long.local)
    print(f"135_02: {clip.frame_count} frames at {clip.fps:g} frames/s, segmented as {long.frame_count} rows "
          f"at {fps:g} frames/s, D = {x.shape[1]}")
    for name in ("pca_svd", "ppca"):
        t = technique(name)
        feats, dt = timed(t.features, long, repeat=2)
        print(f"  {name:8s} features {dt:6.2f} s  {len(feats['boundaries']) - 1} segments")
    short = motion_data(load_clip(amc(SHORT)), fps, 1, 2400)
    x, _ = quaternion_frames(short.local)
    print(f"{SHORT} frames 1-2400: {len(x)} rows; fast vs naive (full SVD per step)")
    b_fast, t_fast = timed(pca_svd_boundaries, x, pk["k"], 0.9, pk["l"], pk["i0"], 3.0, pk["w"], repeat=2)
    b_naive, t_naive = timed(naive_pca_svd, x, pk["k"], 0.9, pk["l"], pk["i0"], 3.0, pk["w"])
    print(f"  pca_svd  fast {t_fast:6.3f} s  naive {t_naive:6.2f} s  ratio {t_naive / t_fast:5.1f}x  "
          f"same boundaries: {b_fast == b_naive}")
    b_fast, t_fast = timed(ppca_boundaries, x, qk["k"], qk["T"], qk["delta"], 0.95, repeat=2)
    b_naive, t_naive = timed(naive_ppca, x, qk["k"], qk["T"], qk["delta"], 0.95)
    print(f"  ppca     fast {t_fast:6.3f} s  naive {t_naive:6.2f} s  ratio {t_naive / t_fast:5.1f}x  "
          f"same boundaries: {b_fast == b_naive}")


def average_precision(relevant):
    relevant = np.asarray(relevant, dtype=bool)
    hits = np.nonzero(relevant)[0]
    if len(hits) == 0:
        return None
    return float(np.mean(np.cumsum(relevant)[hits] / (hits + 1)))


def quality(configs):
    rows = [line.rstrip("\n").split("\t") for line in open(DATA / "labels.tsv")][1:]
    labels = {r[0]: set(r[5].split(",")) for r in rows}
    queries = [line.rstrip("\n").split("\t") for line in open(DATA / "queries.tsv")][1:]
    datas = {c: motion_data(load_clip(amc(c)), 30.0) for c in labels}
    rng = np.random.default_rng(0)
    for name, params in configs:
        t = technique(name, **params)
        t0 = time.perf_counter()
        entries = [Entry(c, "", t.features(d), d.frame_map, 0) for c, d in datas.items()]
        t_index = time.perf_counter() - t0
        aps, rand, pooled = [], [], []
        t0 = time.perf_counter()
        for qname, qclip, start, end, cls in queries:
            q = datas[qclip].segment(int(start), int(end))
            res = [m for m in t.search(Query(q, qclip, int(start), int(end), cls), entries, top=None)
                   if m.clip != qclip]
            rel = [cls in labels[m.clip] for m in res]
            ap = average_precision(rel)
            if ap is None:
                print(f"    {qname:10s} no other relevant clip: left out")
                continue
            aps.append(ap)
            rand.append(np.mean([average_precision(rng.permutation(rel)) for _ in range(500)]))
            pooled += [(m.score, r) for m, r in zip(res, rel)]
            print(f"    {qname:10s} AP {ap:.3f}  (random {rand[-1]:.3f})")
        t_query = (time.perf_counter() - t0) / len(queries)
        pooled.sort()
        rel = np.array([r for _, r in pooled])
        f1 = 2 * np.cumsum(rel) / (np.arange(1, len(rel) + 1) + rel.sum())
        i = int(np.argmax(f1))
        print(f"  {name} {params or 'defaults'}: mean AP {np.mean(aps):.3f} over {len(aps)} queries "
              f"(random {np.mean(rand):.3f}); index {t_index:.1f} s, {t_query:.2f} s/query; "
              f"pooled best F1 {f1[i]:.3f} at score <= {pooled[i][0]:.3f} (threshold {t.threshold})")


# ---------------------------------------------------------------------------------------------------
# --scale N: an in-memory library of N frames at 30 frames/s

QUERY_ROWS = 60  # a 2-second query at 30 frames/s


def _nlerp(a, t):
    """Rows of ``a`` at fractional positions ``t`` (linear interpolation; quaternions renormalised)."""
    i = np.minimum(np.floor(t).astype(np.int64), len(a) - 2)
    f = (t - i).reshape((-1,) + (1,) * (a.ndim - 1))
    return a[i] * (1 - f) + a[i + 1] * f


def warped(md, factor, rng, noise):
    """``md`` played ``factor`` times as long (0.8-1.25), optionally with noise on the quaternions."""
    n = max(2, int(round(md.frame_count * factor)))
    t = np.linspace(0, md.frame_count - 1, n)
    local = _nlerp(md.local, t)
    world = _nlerp(md.world, t)
    if noise:
        local = local + rng.normal(scale=noise, size=local.shape)
        world = world + rng.normal(scale=noise, size=world.shape)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    world /= np.linalg.norm(world, axis=-1, keepdims=True)
    return MotionData(md.joint_names, _nlerp(md.positions, t), world, local, md.fps, np.arange(1, n + 1),
                      md.rest_offsets, md.name, md.parents)


def scale_run(name, frames, queries, noise, seed=0):
    """Build ``name``'s features for a library of ``frames`` frames and time queries; prints one line."""
    sources = [motion_data(load_clip(p), 30.0) for p in sorted((DATA / "asfamc").glob("*/*.amc"))]
    rng = np.random.default_rng(seed)
    t = technique(name)
    entries, total, build, copy = [], 0, 0.0, 0
    while total < frames:
        for md in sources:
            v = warped(md, rng.uniform(0.8, 1.25), rng, noise)
            t0 = time.perf_counter()
            feats = t.features(v)
            build += time.perf_counter() - t0
            entries.append(Entry(f"{md.name}~{copy}", "", feats, v.frame_map, v.frame_count))
            total += v.frame_count
            if total >= frames:
                break
        copy += 1
    t0 = time.perf_counter()
    prepared = t.prepare(entries)
    prep = time.perf_counter() - t0
    long = [m for m in sources if m.frame_count > QUERY_ROWS + 10]
    times, first = [], None
    for _ in range(queries):
        md = long[rng.integers(len(long))]
        s = int(rng.integers(0, md.frame_count - QUERY_ROWS))
        q = Query(md.segment(int(md.frame_map[s]), int(md.frame_map[s + QUERY_ROWS - 1])), md.name)
        t0 = time.perf_counter()
        res = t.search(q, prepared, top=10)
        times.append(time.perf_counter() - t0)
        first = first or (q, res)
    q, res = first
    t0 = time.perf_counter()
    ref = t._search_plain(q, entries, 10, None)
    t_plain = time.perf_counter() - t0
    same = [m.clip for m in res] == [m.clip for m in ref] and all(
        abs(a.score - b.score) <= 1e-9 * max(1.0, abs(b.score)) for a, b in zip(res, ref))
    segs = sum(len(e.features["boundaries"]) - 1 for e in entries)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"  {name:8s} {total:9,d} frames {len(entries):5d} clips {segs:6d} segments | build {build:7.1f} s "
          f"({total / build:7,.0f} frames/s) + stack {prep:5.2f} s | query median {statistics.median(times):.3f} s "
          f"(min {min(times):.3f}, max {max(times):.3f}; plain loop {t_plain:.2f} s, same top 10: {same}) | "
          f"peak {peak:,.0f} MB", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ap", action="store_true", help="also compute mean average precision on queries.tsv")
    ap.add_argument("--thesis", action="store_true", help="with --ap: also the thesis's information test")
    ap.add_argument("--scale", type=int, metavar="N", help="only: build a library of N frames (30 frames/s) from "
                    "time-warped copies of the shared clips and time the build and 60-frame top-10 queries")
    ap.add_argument("--queries", type=int, default=7, help="with --scale: number of queries timed (median)")
    ap.add_argument("--noise", type=float, default=0.0, help="with --scale: noise on quaternion components "
                    "(e.g. 0.005; it also makes the constant dofs vary)")
    ap.add_argument("--only", choices=("pca_svd", "ppca"), help="with --scale: one technique, in this process")
    args = ap.parse_args()
    if args.scale:
        if args.only:
            scale_run(args.only, args.scale, args.queries, args.noise)
        else:
            print(f"--scale {args.scale:,d}: each technique in its own process (peak memory is its own)")
            for name in ("pca_svd", "ppca"):
                subprocess.run([sys.executable, __file__, "--scale", str(args.scale), "--queries",
                                str(args.queries), "--noise", str(args.noise), "--only", name], check=True)
        sys.exit(0)
    speed()
    if args.ap:
        configs = [("pca_svd", {}), ("ppca", {})]
        if args.thesis:
            configs += [("pca_svd", {"similarity": "information"}), ("ppca", {"similarity": "information"})]
        quality(configs)
