"""Match rules for dtw_3d's forward cost on held-out subject folds: one global threshold against
thresholds scaled per query by (s / 0.15 m) ** p, for the shipped pose spread s (``match_scale``)
and the other per-query measures tried beside it. Each row's power p (0, 0.25, ..., 1), and for the
last row the measure too, is chosen by an inner 5-fold subject cross-validation of pooled F1 on
the training subjects, its threshold on all of them; F1 is pooled over the held-out subjects'
(query, clip) pairs of the three query sets (docs/generalisation.md).

    nice .venv/bin/python bench/match_rules.py        # reads bench/generalisation.py's tables

The measures, of the query's cloud joints at canonical limb lengths:
  spread          the shipped one: RMS distance of each joint from its mean place relative to the
                  root, on the searched part (the most active 8 s of a longer query)
  whole spread    the same on the whole query
  heading spread  the same in the hips' heading frame (turning does not count)
  vertical spread heights only
  travel spread   not relative to the root (travel counts)
  speed           mean joint speed (m/s)
  self cost       mean, median dtw_3d local cost between 3000 random pairs of the query's frames
"""

import argparse
import os
import pathlib
import sys

import numpy as np

from motion_index.indexers import Query
from motion_index.indexers.dtw.dtw_3d import CLOUD_JOINTS, pose_spread
from motion_index.indexers.evaluation import folds as F
from motion_index.indexers.evaluation.heldout import QUERY_SETS, Tables
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.library.labels import read_labels, read_queries

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))
METHOD = "dtw_3d/two_way=0"   # the forward cost, on which the default's decisions are made


def measures(tech, qdata, rng):
    names = list(qdata.joint_names)
    idx = [names.index(j) for j in CLOUD_JOINTS]
    p = tech._positions(qdata)[:, idx]
    rel = p - p[:, :1]
    side = p[:, CLOUD_JOINTS.index("rfemur")] - p[:, CLOUD_JOINTS.index("lfemur")]
    a = np.arctan2(side[:, 1], side[:, 0])[:, None]          # heading in the ground (x, y) plane
    turned = np.stack([np.cos(a) * rel[..., 0] + np.sin(a) * rel[..., 1],
                       -np.sin(a) * rel[..., 0] + np.cos(a) * rel[..., 1], rel[..., 2]], axis=2)
    pairs = rng.integers(0, len(p), (2, 3000))
    cost = tech.frame_costs(qdata, idx, tech.joint_weights(CLOUD_JOINTS), pairs[0], pairs[1])
    rms = lambda x: float(np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=-1))))
    return {"whole spread": pose_spread(p), "heading spread": rms(turned),
            "vertical spread": float(np.sqrt(np.mean((rel[..., 2] - rel[..., 2].mean(axis=0)) ** 2))),
            "travel spread": rms(p),
            "speed": float(np.linalg.norm(np.diff(p, axis=0), axis=2).mean() * qdata.fps) if len(p) > 1 else 0.0,
            "self cost mean": float(np.mean(cost)), "self cost median": float(np.median(cost))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", default=str(DATA / "asfamc"))
    ap.add_argument("--labels", default=str(DATA / "labels.tsv"))
    ap.add_argument("--queries", default=str(DATA / "queries.tsv"))
    ap.add_argument("--cache", default="/tmp/motion_index_features")
    ap.add_argument("--tables", default="/tmp/motion_index_tables")
    args = ap.parse_args(argv)
    index = LibraryIndex(args.library, cache=args.cache, labels=args.labels)
    tables = Tables(index, read_labels(args.labels), read_queries(args.queries), cache_dir=args.tables)
    tech, _ = tables.entries("dtw_3d", {"two_way": 0})
    rng = np.random.default_rng(0)
    data = {}
    for s in QUERY_SETS:
        base = tables.labelled([METHOD], s, seeds=False)
        segs = tables.segments(s)
        per = [measures(tech, tables.query_data(g), rng) for g in segs]
        spreads = {"spread": np.array([tech.query_pose_spread(Query(tables.query_data(g), clip=g.clip)) for g in segs])}
        spreads |= {k: np.array([m[k] for m in per]) for k in per[0]}
        table = base.tables[METHOD]
        data[s] = F.Labelled({k: table for k in spreads}, base.classes_of, base.subject_of, {},
                             base.unit_classes, spreads)
    folds = F.subject_folds(data["clips"].subjects())
    names = list(data["clips"].spreads)

    def show(label, chooser):
        held = F.cross_validate(data, folds, chooser)
        method, rule = chooser(dict(data))
        tuned = F.summarise_folds([F.apply_choice(data, frozenset(data["clips"].subjects()), method, rule)])
        got = F.summarise_folds(held)
        per = " ".join(f"{s} {F.summarise_folds(held, s)['f1']:.3f}" for s in QUERY_SETS)
        print(f"{label:44s} held-out F1 {got['f1']:.3f} ({per}); tuned {tuned['f1']:.3f}: {method.label()}, {rule.label()}")
        return held

    print(f"{METHOD}: {len(folds)} folds (leave one subject out)")
    show("one global threshold", F.rule_only(F.Single("spread"), ("absolute",)))
    show("spread, power fixed at 0.5", F.rule_only(F.Scaled("spread", 0.5), ("absolute",)))
    for n in names:
        held = show(f"{n}, power chosen on folds", F.scaled_rule(n))
        if n == "spread":
            powers = [h.method.power for h in held]
            print(f"{'':44s} powers chosen: " + ", ".join(f"{p:g} x{powers.count(p)}" for p in sorted(set(powers))))
    show("measure and power chosen on folds", F.scaled_rule(tuple(names)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
