"""Command line: index a library, search it, evaluate the techniques, time them.

``python -m motion_index index|search|evaluate|bench-pairs ...`` (``demo`` lives in demo.py).
Errors a user can fix print one line naming the problem and exit with code 2.
"""

import argparse
import json
import os
import sys
import time
import traceback
import warnings

from .io_amc.errors import MotionIndexError, printable
from .io_amc.errors import FileWarning
from .indexers.registry import DEFAULT_TECHNIQUE, TECHNIQUES
from .indexers import names
from .indexers.library.labels import LabelsError, read_labels, read_queries
from .indexers.library.index import LibraryIndex, default_cache_dir

EXIT_USAGE = 2
EXIT_INTERNAL = 70   # EX_SOFTWARE: an internal error
EXIT_PIPE = 141      # 128 + SIGPIPE: what a shell shows for a tool stopped by a closed pipe


class CliError(Exception):
    """A one-line error for the user (exit code 2)."""


class _HelpNotWritten(Exception):
    """argparse's output to stdout (--help, a subcommand's --help) could not be written."""

    def __init__(self, error):
        super().__init__(getattr(error, "strerror", None) or str(error))


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose output to stdout (``--help``) fails like every other output:
    argparse drops a failed write (its ``_print_message`` ignores OSError) and exits 0, so
    ``--help | head -c0`` gave exit 0 with the help lost. A closed pipe propagates as
    BrokenPipeError (:func:`main`: exit 141, quietly), any other failure as one line (exit 2).
    Its messages to stderr (a usage error) are written as argparse writes them."""

    def _print_message(self, message, file=None):
        if not message or file is None or file is not sys.stdout:
            return super()._print_message(message, file)
        try:
            file.write(message)
        except BrokenPipeError:
            raise
        except (OSError, ValueError, AttributeError) as e:   # a full disk; a stdout closed here
            raise _HelpNotWritten(e) from None

    def error(self, message):
        """A usage error, its words escaped (``unrecognized arguments`` repeats them as given)."""
        super().error(printable(message))


def _techniques(name, params=()):
    """Technique objects for a name or ``all`` (every technique module present)."""
    known = names()
    kwargs = _params(params)
    if name == "all":
        if not known:
            raise CliError("no technique is available")
        if kwargs:
            raise CliError("--param needs a single --technique, not all")
        return [TECHNIQUES[n]() for n in known]
    if name not in TECHNIQUES:
        raise CliError(f"unknown technique {name!r}; choose from {', '.join(known + ['all'])}")
    try:
        return [TECHNIQUES[name](**kwargs)]
    except (TypeError, ValueError) as e:
        raise CliError(str(e)) from None


def _params(items):
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CliError(f"--param expects NAME=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
        except (ValueError, RecursionError) as e:   # [[[[... past Python's stack; 5000 digits
            why = "nested too deeply" if isinstance(e, RecursionError) else "a number too long to read"
            raise CliError(f"--param {key}: {why}") from None
    return out


def _index(args):
    return LibraryIndex(args.library, cache=args.cache, labels=getattr(args, "labels", None))


def _progress(enabled):
    if not enabled:
        return None

    def show(done, total, clip):
        print(f"\r  {done}/{total} {printable(clip):<24}", end="" if done < total else "\n", file=sys.stderr,
              flush=True)
    return show


def _update(index, techs, args):
    report = index.update(techs, workers=args.workers, progress=_progress(getattr(args, "progress", False)),
                          warm=getattr(args, "warm", False))
    if report.clips == 0:
        reasons = "; ".join(str(s) for s in report.skipped[:3])
        raise CliError(f"no readable clip in {index.library}" + (f" ({reasons})" if reasons else ""))
    return report


def cmd_index(args):
    techs = _techniques(args.technique, args.param)
    index = _index(args)
    report = _update(index, techs, args)
    _say(f"library {index.library}", f"cache   {index.cache_dir}")
    if index.labels_warning:
        _say(index.labels_warning)
    _summary(report)
    return 0


def cmd_search(args):
    if args.technique == "all":
        raise CliError("search needs one technique, not all")
    tech = _techniques(args.technique, args.param)[0]
    index = _index(args)
    query = index.query(args.query)  # checks the clip and range before any indexing
    report = _update(index, [tech], args)
    for skip in report.skipped:   # left out of the ranking: say so, as index does
        _say(f"motion_index: warning: skipped {skip}", file=sys.stderr)
    matches = index.search(query, tech, top=args.top, joints=args.joints, update=False)
    if args.json:
        print(json.dumps({"query": args.query, "technique": tech.name,
                          "matches": [m.to_dict() for m in matches]}, indent=1))
        return 0
    _say(f"query {args.query}  technique {tech.name}  ({len(matches)} shown)")
    _say(f"{'rank':>4}  {'clip':<12} {'score':>12}  {'match':<5} {'frames':<13} path")
    for i, m in enumerate(matches, 1):
        frames = f"{m.start}-{m.end}" if m.start is not None else "-"
        _say(f"{i:>4}  {m.clip:<12} {m.score:>12.4g}  {'yes' if m.match else 'no':<5} {frames:<13} {m.path}")
    return 0


def cmd_evaluate(args):
    from .indexers.evaluation.measures import evaluation_warnings, run_evaluation
    from .indexers.evaluation.report import check_report_folder, write_report
    check_report_folder(args.out)   # before the run: a user's file there is refused, not replaced
    tables = getattr(args, "tables", None)
    if tables:   # before the run: a file, a folder that cannot be written (again below, with the names)
        from .indexers.evaluation.score_table import check_tables_folder
        check_tables_folder(tables)
    techs = _techniques(args.technique, args.param)
    labels = read_labels(args.labels)
    queries = read_queries(args.queries)
    index = _index(args)
    known = index.clips()
    if not any(c in known for c in labels):   # every figure would be n/a, with exit 0
        shown = ", ".join(sorted(labels)[:3]) + (" ..." if len(labels) > 3 else "")
        raise LabelsError(args.labels, None, f"none of its {len(labels)} labelled clips ({shown}) is in the library "
                                             f"{index.library}: nothing could be scored")
    built = {}
    for q in queries:   # before any indexing: each query's clip and frames, named by its line
        try:
            built[q.name] = index.query(f"{q.clip}:{q.start}-{q.end}")
        except MotionIndexError as e:
            raise LabelsError(args.queries, q.line, f"query {q.name}: {e.reason}") from None
    sets = _check_folds(args, index, labels) if args.folds is not None else None
    if sets is not None:
        for q in queries:   # the held-out folds place a query by its clip's subject
            if q.clip not in labels:
                _say(f"motion_index: warning: {args.queries}:{q.line}: query {q.name}: clip {q.clip} has no row in "
                      f"{args.labels}, so no subject to hold it out with: --folds leaves it out of the tsv query set",
                      file=sys.stderr)
    held = _tables(args, index, techs, labels, queries, sets) if args.folds is not None and tables else None
    t0 = time.perf_counter()
    report = _update(index, techs, args)
    _summary(report)
    if args.folds is not None:   # the folds hold the clips the build indexed, not those it skipped
        indexed = set.intersection(*(index.indexed_clips(t) for t in techs))
        _check_folds(args, index, labels, indexed)
    for text in evaluation_warnings(index, labels, queries, args.labels):
        _say(f"motion_index: warning: {text}", file=sys.stderr)
    result = run_evaluation(index, techs, queries, labels, built=built)
    if args.folds is not None:
        result["heldout"] = _heldout(args, index, techs, labels, queries, sets, indexed, held)
    result["seconds"] = time.perf_counter() - t0
    js, page = write_report(result, args.out)
    _say(f"{'technique':<10} {'query':<10} {'FP ratio':>9} {'FN ratio':>9} {'prec':>6} {'recall':>6} "
          f"{'F1':>6} {'AP':>6} {'randAP':>6}")
    f = lambda v: "   n/a" if v is None else f"{v:6.3f}"
    for name, t in result["techniques"].items():
        for r in t["queries"] + [dict(t["overall"], query="overall", ap=t["overall"]["map"],
                                      random_ap=t["overall"]["random_map"])]:
            _say(f"{name:<10} {r['query']:<10} {f(r['thesis_fp_ratio']):>9} {f(r['thesis_fn_ratio']):>9} "
                  f"{f(r['precision'])} {f(r['recall'])} {f(r['f1'])} {f(r['ap'])} {f(r['random_ap'])}")
    _say(f"wrote {js}", f"wrote {page}")
    return 0


def _check_folds(args, index, labels, known=None):
    """``--folds`` and ``--query-sets`` checked before any indexing; returns the query set names.
    The subjects are those of the labelled library clips, as the held-out tables have them
    (``known``: the clips the build indexed, to check again after it)."""
    from .indexers.evaluation.heldout import QUERY_SETS
    sets = args.query_sets.split(",")
    bad = [s for s in sets if s not in QUERY_SETS]
    if bad:
        raise CliError(f"unknown query set(s) {', '.join(bad)}; choose from {', '.join(QUERY_SETS)}")
    where = "the library has" if known is None else "its readable clips have"
    known = index.clips() if known is None else known
    subjects = {labels[c].actor for c in labels if c in known}
    if len(subjects) < 2:
        raise CliError(f"--folds needs labelled clips of at least 2 subjects to hold one out; {where} "
                       f"{len(subjects)} ({', '.join(sorted(subjects)) or 'none'})")
    if args.folds < 0 or args.folds == 1 or args.folds > len(subjects):
        raise CliError(f"--folds must be 0 (leave one subject out) or 2 to {len(subjects)}")
    return sets


def _seeds(methods):
    """Whether the held-out run needs the seed tables (fusion's feedback)."""
    return "fusion" in methods or len(methods) > 1


def _tables(args, index, techs, labels, queries, sets):
    """The score tables of ``evaluate --folds --tables``, made before any indexing so that the
    folder and the files at the names the run will write are checked first (``Tables.check``):
    a file there that this program did not write was refused only after the whole library had
    been indexed. A clip that cannot be read is left out, as the build leaves it out."""
    from .indexers.evaluation.heldout import Tables
    tables = Tables(index, labels, queries, cache_dir=args.tables, unreadable=True)
    methods = [t.name for t in techs]
    tables.check(methods, sets, seeds=_seeds(methods))
    return tables


def _heldout(args, index, techs, labels, queries, sets, clips, tables=None):
    """``evaluate --folds``: subject-disjoint folds over the query sets (see
    indexers/evaluation/folds.py; checked by :func:`_check_folds`) of the indexed ``clips``;
    prints the held-out table and returns its rows. ``tables``: those :func:`_tables` made."""
    from .indexers.evaluation import folds as F
    from .indexers.evaluation.heldout import Tables, format_rows, heldout_rows
    methods = [t.name for t in techs]
    if tables is None:
        tables = Tables(index, labels, queries, cache_dir=args.tables, clips=clips)
    else:
        tables.keep(clips)
    data = {s: tables.labelled(methods, s, seeds=_seeds(methods)) for s in sets}
    subjects = data[sets[0]].subjects()
    folds = F.subject_folds(subjects, args.folds or None)
    rows = heldout_rows(data, [m for m in methods if m != "fusion"], folds)
    _say(f"held out: {len(subjects)} subjects in {len(folds)} folds; every threshold, weight and choice "
          f"made on the other folds")
    _say(*format_rows(rows, sets))
    return {"folds": [sorted(f) for f in folds], "query_sets": sets, "rows": rows}


def cmd_bench_pairs(args):
    from .indexers.evaluation.measures import BENCH_CLIPS, time_pairs
    techs = _techniques(args.technique, args.param)
    clips = list(BENCH_CLIPS) if args.clips is None else _clip_list(args.clips)
    index = _index(args)
    missing = [c for c in clips if c not in index.clips()]
    if missing:
        raise CliError(f"bench clip(s) not in the library {index.library}: {', '.join(missing)}")
    _update(index, techs, args)
    n = len(clips) ** 2
    _say(f"{len(clips)} clips ({', '.join(clips)}), {n} ordered pairs, whole-clip queries")
    _say(f"{'technique':<10} {'features s':>10} {'pairs s':>10} {'ms/pair':>10}")
    rows = time_pairs(index, techs, clips, progress=lambda r: _say(
        f"{r['technique']:<10} {r['features_seconds']:>10.3f} {r['seconds']:>10.3f} "
        f"{1000 * r['seconds_per_pair']:>10.2f}", flush=True))
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


def _clip_list(text):
    """The clip ids of ``--clips`` (comma separated, spaces around them dropped). An empty value
    ran the ten default clips without a word; an empty name (``35_01,,07_01``) was an error ending
    in nothing; a clip named twice would be timed twice."""
    clips = [c.strip() for c in text.split(",")]
    if not any(clips):
        raise CliError("--clips is empty: give comma-separated clip ids, or leave --clips out for the ten bench clips")
    if not all(clips):
        raise CliError(f"--clips {text!r} has an empty clip name (two commas together, or one at an end)")
    twice = sorted({c for c in clips if clips.count(c) > 1})
    if twice:
        raise CliError(f"--clips names {', '.join(twice)} twice")
    return clips


def _parser():
    p = Parser(prog="motion_index", description="Index and search CMU motion capture clips.")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, technique_default=None):
        sp.add_argument("--library", required=True, help="folder of ASF/AMC and BVH clips (searched recursively)")
        sp.add_argument("--technique", required=technique_default is None, default=technique_default,
                        help=f"{', '.join(names())} or all"
                             + (f" (default: {technique_default})" if technique_default else ""))
        sp.add_argument("--param", action="append", metavar="NAME=VALUE",
                        help="technique parameter (JSON value), repeatable")
        sp.add_argument("--cache", help="cache folder (default: $MOTION_INDEX_CACHE or ~/.cache/motion_index/...; "
                                        "in Blender, the extension's, which the panel uses)")
        sp.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores; 1: serial)")
        sp.add_argument("--progress", action="store_true", help="show indexing progress on stderr")

    sp = sub.add_parser("index", help="build or update the index of a library")
    common(sp)
    sp.add_argument("--warm", action=argparse.BooleanOptionalAction, default=True,
                    help="also compute the per-clip values searches need (dtw_3d's two-way statistics "
                         "and hubness), so no later search pays for them, as the panel's Build Index "
                         "does (default); --no-warm leaves them to the searches that meet the clips")
    sp.set_defaults(run=cmd_index)

    sp = sub.add_parser("search", help="rank the library's clips against a query")
    common(sp, DEFAULT_TECHNIQUE)
    sp.add_argument("--query", required=True, help="CLIP, CLIP:START-END (1-based inclusive) or an .amc or .bvh path")
    sp.add_argument("--top", type=int, default=10, help="number of matches (0: all)")
    sp.add_argument("--joints", default=None, help="body part (upper, lower, arms, legs, ...) or bone list")
    sp.add_argument("--json", action="store_true", help="print JSON")
    sp.set_defaults(run=cmd_search)

    sp = sub.add_parser("evaluate", help="score the techniques on labelled queries; write report.json/html")
    common(sp, "all")
    sp.add_argument("--labels", required=True, help="labels.tsv")
    sp.add_argument("--queries", required=True, help="queries.tsv")
    sp.add_argument("--out", required=True, help="folder for report.json and report.html")
    sp.add_argument("--folds", type=int, default=None, metavar="K",
                    help="also evaluate on K subject-disjoint folds (0: leave one subject out): rules, "
                         "weights and choices made on the other folds, figures on the held-out one")
    sp.add_argument("--query-sets", default="tsv,clips,windows",
                    help="query sets for --folds: tsv (queries.tsv), clips (every labelled clip whole), "
                         "windows (a random 2-6 s window of each clip, fixed seed)")
    sp.add_argument("--tables", default=None,
                    help="folder to keep the complete rankings for --folds (default: not kept)")
    sp.set_defaults(run=cmd_evaluate)

    sp = sub.add_parser("bench-pairs", help="the thesis's timing test: all ordered pairs of ten clips")
    common(sp, "all")
    sp.add_argument("--clips", help="comma-separated clip ids (default: the ten shared bench clips)")
    sp.add_argument("--json", action="store_true", help="also print the rows as JSON")
    sp.set_defaults(run=cmd_bench_pairs)

    sp = sub.add_parser("demo", help="build a demo .blend (needs bpy)")
    sp.add_argument("rest", nargs=argparse.REMAINDER)
    sp.set_defaults(run=None)
    return p


def main(argv=None, cache_base=None):
    """Run one command; its exit code. ``cache_base``: the folder that holds one cache folder per
    library when --cache is not given (the Blender command passes the extension's, which the panel
    uses; None: $MOTION_INDEX_CACHE or ~/.cache/motion_index).

    Output that cannot be written fails the command, so a script never takes lost output for
    success: a closed stdout is refused before any work (2), a closed pipe (``| head -1``) ends it
    quietly with EXIT_PIPE, any other write error (a full disk) is one line (2)."""
    if sys.stderr is None:   # started with fd 2 closed: messages are lost, never written to stdout instead
        sys.stderr = open(os.devnull, "w")
    if sys.stdout is None:   # started with fd 1 closed (``>&-``): print() would drop everything
        return _fail("standard output is closed; send it to a file or to /dev/null")
    try:
        code = _main(argv, cache_base)
    except BrokenPipeError:
        return _output_lost(EXIT_PIPE)
    except _HelpNotWritten as e:
        return _output_lost(EXIT_USAGE, f"standard output: {e}")
    except SystemExit as e:   # argparse: --help, a usage error
        code = e.code
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return _output_lost(EXIT_PIPE)
    except (OSError, ValueError) as e:   # a full disk; a stdout closed in this process
        return _output_lost(EXIT_USAGE, f"standard output: {getattr(e, 'strerror', None) or e}")
    return code


def _output_lost(code, message=None):
    """Give up on stdout: what is still buffered goes to /dev/null, so the interpreter's own flush
    at exit adds no "Exception ignored" lines (Python's documented recipe for BrokenPipeError)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):   # not a real file (a test's capture)
        pass
    return code if message is None else _fail(message, code)


def _main(argv=None, cache_base=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "demo":
        try:
            import importlib
            demo = importlib.import_module(f"{__package__}.demo")  # it owns its own arguments
        except ModuleNotFoundError as e:
            if e.name != f"{__package__}.demo":
                raise
            return _fail("the demo command needs demo.py, which is not in this installation")
        return demo.main(argv[1:], parser_class=Parser) or 0
    args = _parser().parse_args(argv)
    if cache_base and getattr(args, "library", None) and getattr(args, "cache", "") is None:
        args.cache = os.path.join(cache_base, os.path.basename(default_cache_dir(args.library)))
    if getattr(args, "top", None) is not None and args.top < 0:
        return _fail(f"--top must be 0 (all matches) or more, not {args.top}")
    if getattr(args, "top", None) == 0:
        args.top = None
    if getattr(args, "workers", None) is not None and not 1 <= args.workers <= max_workers():
        return _fail(f"--workers must be from 1 to {max_workers()} (4 per core of this machine), not {args.workers}")
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return args.run(args) or 0
    except (CliError, MotionIndexError) as e:
        return _fail(str(e))
    except BrokenPipeError:   # stdout's reader has gone (``| head -1``): main ends quietly
        raise
    except OSError as e:  # an unwritable cache folder, an unreadable file
        return _fail(f"{e.filename or ''}: {e.strerror or e}" if e.filename else str(e))
    except KeyboardInterrupt:
        return _fail("interrupted; the cache keeps the clips finished so far", 130)
    except Exception:  # a bug, not the user's input: say so, with the traceback to report
        _say(*traceback.format_exc().rstrip("\n").split("\n"), file=sys.stderr)
        return _fail("internal error (the traceback above is a bug in motion_index; please report it)", EXIT_INTERNAL)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """The project's own warnings (a file read as Latin-1) as one plain line; others as Python prints them."""
    if issubclass(category, FileWarning):
        _say(f"motion_index: warning: {message}", file=sys.stderr)
    else:
        _say(*warnings.formatwarning(message, category, filename, lineno, line).rstrip("\n").split("\n"),
             file=sys.stderr)


def max_workers():
    """The most worker processes a build may ask for: 4 per core (thousands would only thrash)."""
    return 4 * (os.cpu_count() or 1)


def _fail(message, code=EXIT_USAGE):
    _say(f"motion_index: error: {' '.join(str(message).split())}", file=sys.stderr)
    return code


def _say(*lines, file=None, flush=False):
    """Print ``lines``, one a line, through :func:`printable`: a file or clip name holding terminal
    controls (ESC, a bidi override, a newline) shows them escaped, never rewrites the terminal."""
    print("\n".join(printable(line) for line in lines), file=file or sys.stdout, flush=flush)


def _summary(report):
    """A build's summary (:meth:`BuildReport.summary`), each of its lines escaped alone."""
    _say(report.headline(), *("  " + line for line in report.skipped_lines()))


if __name__ == "__main__":
    sys.exit(main())
