"""Mean average precision of rank fusion beside its members, on two query sets in one run.

* queries.tsv: the shared example queries (kick has no other relevant clip: not averaged);
* clip queries: the middle 4 seconds of every labelled clip, once per class that another clip
  shares (relevant = the other clips of that class), a larger set that the members and k were
  not tuned on (the feedback window was chosen on both sets: docs/evaluation.md); printed as the mean over
  queries and the mean over classes (walk is 44 of the 95 clips).

Each member ranks every clip once per query (top=None); fusion without feedback fuses those very
rankings with its own code (``Fusion._fuse``), so the figures are those of
``technique("fusion", feedback=0)``. AP is the tie-aware AP of ``evaluate``; a random ranking's
expected AP is printed too.

    .venv/bin/python bench/fusion_map.py            # default members and k, without and with feedback
    .venv/bin/python bench/fusion_map.py --sweep    # k = 0, 1, 5, 10, 20, 60, member subsets and
                                                    # feedback seeds, weights and windows
    .venv/bin/python bench/fusion_map.py --random-windows 3 6   # feedback on random windows

The feedback lines run ``technique("fusion").search`` itself for every query (the seed's middle
is cut from the clip in memory, as the library would read it from its file), hence their time.
"""

import argparse
import itertools
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from features_map import clip_queries, load  # noqa: E402

from motion_index.indexers import technique  # noqa: E402
from motion_index.indexers.base import Query  # noqa: E402
from motion_index.indexers.entries import Entry  # noqa: E402
from motion_index.indexers.evaluation.measures import score_ranking  # noqa: E402
from motion_index.indexers.motion_data import motion_data  # noqa: E402

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))


def query_sets(datas, classes, qdata):
    tsv = [(q["query"], q["clip"], q["class"], d) for q, d in qdata]
    loo = [(f"{n}:{c}", n, c, seg) for n, c, seg in clip_queries(datas, classes, 4)]
    return tsv, loo


def random_windows(datas, classes, seconds, seed):
    """Like the clip queries, but each a window of ``seconds`` at a random place in its clip
    (not the middle), to check that feedback does not only help middles find middles."""
    rng = np.random.default_rng(seed)
    out = []
    for name, d in datas.items():
        n = min(len(d.positions), int(round(seconds * d.fps)))
        a = int(rng.integers(0, len(d.positions) - n + 1))
        seg = d.segment(int(d.frame_map[a]), int(d.frame_map[a + n - 1]))
        for c in sorted(classes[name]):
            if any(c in k for o, k in classes.items() if o != name):
                out.append((f"{name}:{c}", name, c, seg))
    return out


def rankings(members, datas, clips, queries):
    """{member: [matches of every clip, per query]} and the seconds each member took."""
    out, secs = {}, {}
    for m in members:
        entries = [Entry(n, "", m.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]
        t0 = time.perf_counter()
        out[m.name] = [m.search(Query(d, qc, label=cls), entries, top=None) for _, qc, cls, d in queries]
        secs[m.name] = time.perf_counter() - t0
    return out, secs


def aps(lists, queries, classes):
    res = []
    for ms, (_, qc, cls, _) in zip(lists, queries):
        row = score_ranking(ms, classes, cls, own_clip=qc)
        res.append((row["ap"], row["random_ap"], cls))
    return res


def summary(res, by_class=False):
    got = [(a, r, c) for a, r, c in res if a is not None]
    mean = float(np.mean([a for a, _, _ in got]))
    if not by_class:
        return mean
    per = {}
    for a, _, c in got:
        per.setdefault(c, []).append(a)
    return mean, float(np.mean([np.mean(v) for v in per.values()]))


def fused(member_lists, names, k, n):
    """``technique("fusion", members=names, k=k, feedback=0)`` on the members' rankings of
    every query."""
    fusion = technique("fusion", members=",".join(names), k=k, feedback=0)
    return [fusion._fuse([[member_lists[m][i] for m in names]], [1.0], n, n, None)
            for i in range(len(member_lists[names[0]]))]


def joined_entries(datas, clips):
    """Every clip's entry for the default fusion members (the feedback parameters do not change
    them), computed once for all the feedback lines."""
    fusion = technique("fusion")
    return [Entry(n, "", fusion.features(d), d.frame_map, clips[n].frame_count) for n, d in datas.items()]


def with_feedback(entries, clips, queries, **params):
    """``technique("fusion", **params)`` searched in full for every query; its seed queries are
    cut from the clips already in memory (as the library would read them from their files)."""
    fusion = technique("fusion", **params)
    prepared = fusion.prepare(entries, motion=lambda entry, start, end, fps: motion_data(clips[entry.clip], fps, start, end))
    return [fusion.search(Query(d, qc, label=cls), prepared, top=None) for _, qc, cls, d in queries]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", action="store_true", help="also other k values and member subsets")
    ap.add_argument("--random-windows", type=float, nargs="*", metavar="SECONDS",
                    help="only: fusion without and with feedback on one random window of each length per clip")
    args = ap.parse_args(argv)
    datas, classes, qdata, clips = load(DATA)
    classes = {c: tuple(v) for c, v in classes.items()}
    tsv, loo = query_sets(datas, classes, qdata)
    entries = joined_entries(datas, clips)
    if args.random_windows:
        for i, seconds in enumerate(args.random_windows):
            qs = random_windows(datas, classes, seconds, seed=7 + i)
            for fb in (0, 1):
                mean, per_class = summary(aps(with_feedback(entries, clips, qs, feedback=fb), qs, classes), by_class=True)
                print(f"{len(qs)} random {seconds:g}-s windows, fusion feedback={fb}: mean AP {mean:.3f}, per class {per_class:.3f}")
        return 0
    fusion = technique("fusion")
    members = list(fusion.members)
    n = len(datas)
    print(f"{n} clips; {len(tsv)} example queries (queries.tsv), {len(loo)} clip queries (4 s, leave one out)")
    lists = {}
    for name, qs in (("tsv", tsv), ("loo", loo)):
        lists[name], secs = rankings(members, datas, clips, qs)
        print(f"  ranked {name}: " + ", ".join(f"{m} {s:.0f} s" for m, s in secs.items()))

    names_tsv = [q[0] for q in tsv]
    print()
    print(f"{'ranking':40s} {'queries.tsv':>11s}  {' '.join(f'{q[:6]:>6s}' for q in names_tsv)}  "
          f"{'clip q.':>7s} {'classes':>7s}")

    def line(label, res_tsv, res_loo):
        per = " ".join(f"{a:6.3f}" if a is not None else f"{'n/a':>6s}" for a, _, _ in res_tsv)
        mean_loo, mean_cls = summary(res_loo, by_class=True)
        print(f"{label:40s} {summary(res_tsv):11.3f}  {per}  {mean_loo:7.3f} {mean_cls:7.3f}")

    rnd = [(r, r, c) for _, r, c in aps(lists["tsv"]["features"], tsv, classes)]
    rnd_loo = [(r, r, c) for _, r, c in aps(lists["loo"]["features"], loo, classes)]
    line("random ranking (expected AP)", rnd, rnd_loo)
    for m in members:
        line(m.name, aps(lists["tsv"][m.name], tsv, classes), aps(lists["loo"][m.name], loo, classes))

    def fusion_line(names, k):
        label = f"fusion{'' if len(names) == 3 else ' ' + '+'.join(names)} k={k:g}, no feedback"
        line(label, aps(fused(lists["tsv"], names, k, n), tsv, classes),
             aps(fused(lists["loo"], names, k, n), loo, classes))

    def feedback_line(seeds, weight, seconds):
        t0 = time.perf_counter()
        params = {"feedback": seeds, "feedback_weight": weight, "feedback_seconds": seconds}
        got = [aps(with_feedback(entries, clips, qs, **params), qs, classes) for qs in (tsv, loo)]
        line(f"fusion, feedback {seeds} x {weight:g}, {seconds:g} s", *got)
        print(f"{'':40s} ({time.perf_counter() - t0:.0f} s for both query sets)")

    names = [m.name for m in members]
    default_k = float(fusion.defaults["k"])
    fusion_line(names, default_k)
    d = fusion.defaults
    feedback_line(int(d["feedback"]), float(d["feedback_weight"]), float(d["feedback_seconds"]))
    if args.sweep:
        for k in (0.0, 1.0, 5.0, 20.0, 60.0):
            fusion_line(names, k)
        for pair in itertools.combinations(names, 2):
            fusion_line(list(pair), default_k)
        for seeds, weight, seconds in ((1, 0.5, 4.0), (1, 2.0, 4.0), (1, 1.0, 2.0), (1, 1.0, 6.0), (2, 1.0, 4.0)):
            feedback_line(seeds, weight, seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
