"""Held-out evaluation on subject-disjoint folds (indexers/evaluation/folds.py): every technique,
fusion as shipped, fusion chosen on folds, and the choice of technique, each with its match rule
chosen on the training subjects and measured on the held-out ones.

    nice .venv/bin/python bench/generalisation.py                  # leave one subject out
    nice .venv/bin/python bench/generalisation.py --folds 5        # 5 subject folds
    nice .venv/bin/python bench/generalisation.py --methods dtw_3d,dtw_3d/weighting=none

Score tables (every query's complete ranking) are computed once and kept in ``--tables``
(default /tmp/motion_index_tables); the first run takes about 15 minutes on one core, later runs
seconds. Per method and query set it prints held-out mean AP, cross-subject AP (the query
subject's clips removed, relevant = same class from other subjects), F1, the thesis FP/FN ratios
of the chosen rule; beside it the *tuned* figure (rule chosen and measured on all subjects), which
is not a result.
"""

import argparse
import json
import os
import pathlib
import sys
import time

from motion_index.indexers.evaluation import folds as F
from motion_index.indexers.evaluation.score_table import check_tables_folder
from motion_index.indexers.evaluation.heldout import (QUERY_SETS, Tables, class_ap, format_class_ap, format_rows,
                                                      heldout_rows)
from motion_index.indexers.evaluation.report import json_safe
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.library.labels import read_labels, read_queries
from motion_index.io_amc.errors import MotionIndexError

DATA = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", pathlib.Path(__file__).resolve().parents[2] / "shared" / "cmu"))
SINGLE = ("pca_svd", "ppca", "features", "dtw_quat", "dtw_3d")


def main(argv=None):
    """Exit 0; 2 with one line ``error: ...`` for an error the user can fix (MotionIndexError: a
    file in --tables this program did not write, a library or labels file that cannot be read)."""
    try:
        return run(argv)
    except MotionIndexError as e:
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def run(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", default=str(DATA / "asfamc"))
    ap.add_argument("--labels", default=str(DATA / "labels.tsv"))
    ap.add_argument("--queries", default=str(DATA / "queries.tsv"))
    ap.add_argument("--cache", default="/tmp/motion_index_features", help="feature cache folder")
    ap.add_argument("--tables", default="/tmp/motion_index_tables", help="score table folder")
    ap.add_argument("--folds", type=int, default=None, help="subject folds (default: leave one subject out)")
    ap.add_argument("--methods", default=",".join(SINGLE), help="comma list of technique labels")
    ap.add_argument("--sets", default=",".join(QUERY_SETS))
    ap.add_argument("--compute-only", action="store_true")
    ap.add_argument("--fast", help="';' list of the methods fast enough for the default (bench/scale.py, "
                                   "bench/find_similar.py): one more row choosing among them on folds")
    ap.add_argument("--no-fusion", action="store_true")
    ap.add_argument("--details", action="store_true", help="per fold choices")
    ap.add_argument("--classes", action="store_true",
                    help="mean AP per class of every method, all subjects (no choice involved), per query set")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    methods = args.methods.split(";") if ";" in args.methods else args.methods.split(",")
    sets = args.sets.split(",")
    index = LibraryIndex(args.library, cache=args.cache, labels=args.labels)
    labels = read_labels(args.labels)
    t0 = time.perf_counter()

    def progress(label, set_name, done, total):
        if done == total or done % 25 == 0:
            print(f"  {label} {set_name}: {done}/{total} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    check_tables_folder(args.tables)   # before the clips are read: a file, a folder that cannot be written
    tables = Tables(index, labels, read_queries(args.queries), cache_dir=args.tables, progress=progress)
    tables.check(methods, sets)   # and a file at a table's name that is not ours, before any indexing
    data = {s: tables.labelled(methods, s) for s in sets}
    print(f"tables ready in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.compute_only:
        return 0
    if args.classes:
        for s in sets:
            print(f"{s}: mean AP per class, all subjects, no choice involved")
            print("\n".join(format_class_ap(class_ap(data[s], methods), methods)))
    subjects = data[sets[0]].subjects()
    folds = F.subject_folds(subjects, args.folds)
    print(f"{len(subjects)} subjects, {len(folds)} folds ({'leave one subject out' if len(folds) == len(subjects) else 'subject folds'})")
    fast = [m for m in (args.fast.split(";") if args.fast else []) if m in methods]
    rows = heldout_rows(data, methods, folds, fusion=not args.no_fusion, fast=fast)
    print("\n".join(format_rows(rows, sets)))
    if args.details:
        for r in rows:
            print(f"{r['label']}: tuned choice {r['tuned_choice']}")
            for c in r["chosen"]:
                print(f"   held {','.join(c['held'])}: {c['method']}, {c['rule']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(json_safe(rows), f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
