"""Evaluation measures against hand-computed values, the random baseline against enumeration,
and the report files."""

import itertools
import json
import os
import pathlib
import re
import tempfile
from types import SimpleNamespace

import numpy as np
import pytest

from motion_index.indexers.evaluation.measures import (average_precision, decision_measures, random_average_precision,
                                            run_evaluation, score_ranking, summarise,
                                            tie_aware_average_precision)
from motion_index.indexers.library.labels import LabelsError, read_labels, read_queries
from motion_index.indexers.library.index import LibraryIndex
from motion_index.indexers.evaluation.report import svg_bars, write_report


import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)


def test_average_precision_by_hand():
    # relevant at ranks 1, 3 and 6: (1/1 + 2/3 + 3/6) / 3
    assert average_precision([1, 0, 1, 0, 0, 1]) == pytest.approx((1 + 2 / 3 + 0.5) / 3)
    assert average_precision([0, 0, 1]) == pytest.approx(1 / 3)
    assert average_precision([1, 1, 0, 0]) == 1.0
    assert average_precision([0, 0, 0]) is None


def test_decision_measures_by_hand():
    # 10 clips: 4 relevant; the technique says yes to 3 of them and to 2 irrelevant ones
    relevant = [1, 1, 1, 1, 0, 0, 0, 0, 0, 0]
    decided = [1, 1, 1, 0, 1, 1, 0, 0, 0, 0]
    m = decision_measures(decided, relevant)
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (3, 2, 1, 4)
    assert m["precision"] == pytest.approx(3 / 5)
    assert m["recall"] == pytest.approx(3 / 4)
    assert m["f1"] == pytest.approx(2 * 0.6 * 0.75 / (0.6 + 0.75))
    # thesis 5.2: FP / annotated positives, FN / annotated negatives
    assert m["thesis_fp_ratio"] == pytest.approx(2 / 4)
    assert m["thesis_fn_ratio"] == pytest.approx(1 / 6)
    assert m["fp_rate"] == pytest.approx(2 / 6) and m["fn_rate"] == pytest.approx(1 / 4)
    # the thesis's FP ratio can exceed 1: many false alarms, few positives
    assert decision_measures([1] * 6, [1, 0, 0, 0, 0, 0])["thesis_fp_ratio"] == pytest.approx(5.0)
    none = decision_measures([0, 0, 0], [1, 0, 0])
    assert none["precision"] is None and none["recall"] == 0 and none["f1"] == 0


def test_random_ap_matches_enumeration_and_shuffles():
    for n, r in [(1, 1), (2, 1), (5, 2), (6, 3), (7, 7), (8, 1)]:
        aps = []
        for pos in itertools.combinations(range(n), r):  # every placement of the relevant items
            rel = np.zeros(n, bool)
            rel[list(pos)] = True
            aps.append(average_precision(rel))
        assert random_average_precision(n, r) == pytest.approx(np.mean(aps), abs=1e-12)
    rng = np.random.default_rng(1)
    rel = np.zeros(94, bool)
    rel[:43] = True
    shuffled = np.mean([average_precision(rng.permutation(rel)) for _ in range(4000)])
    assert random_average_precision(94, 43) == pytest.approx(shuffled, abs=0.005)
    assert random_average_precision(10, 0) is None


def test_tie_aware_ap_is_the_mean_over_orders_of_the_tied_items():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(2, 8))
        scores = np.sort(rng.integers(0, 3, n)).astype(float)
        rel = rng.random(n) < 0.5
        if not rel.any():
            rel[0] = True
        groups = [np.nonzero(scores == v)[0] for v in np.unique(scores)]
        aps = []
        for orders in itertools.product(*(itertools.permutations(g) for g in groups)):
            aps.append(average_precision(rel[np.concatenate(orders)]))
        assert tie_aware_average_precision(scores, rel) == pytest.approx(np.mean(aps), abs=1e-12)
    assert tie_aware_average_precision([1, 2, 3], [1, 0, 1]) == average_precision([1, 0, 1])
    assert tie_aware_average_precision([0, 0, 0], [0, 0, 0]) is None


def test_score_ranking_leaves_out_own_and_unlabelled_clips():
    M = lambda clip, match: SimpleNamespace(clip=clip, match=match)
    ranking = [M("q", True), M("a", True), M("x", True), M("b", False), M("c", True), M("unlabelled", True)]
    classes = {"q": ("walk",), "a": ("walk", "run"), "b": ("walk",), "c": ("jump",), "x": ("run",)}
    s = score_ranking(ranking, classes, "walk", own_clip="q")
    assert s["ranked"] == 4 and s["relevant"] == 2 and s["matched"] == 3
    assert (s["tp"], s["fp"], s["fn"], s["tn"]) == (1, 2, 1, 0)
    assert s["ap"] == pytest.approx((1 / 1 + 2 / 3) / 2)  # ranking a, x, b, c
    assert s["random_ap"] == pytest.approx(random_average_precision(4, 2))
    total = summarise([dict(s, seconds=1.0), dict(s, seconds=2.0)])
    assert (total["tp"], total["fp"]) == (2, 4) and total["map"] == pytest.approx(s["ap"])
    assert total["seconds"] == 3.0


def test_a_clip_the_technique_did_not_rank_counts_as_a_miss():
    """A labelled library clip missing from the ranking (the technique skipped it) is ranked
    after every ranked clip, tied with the other missing ones, and not matched: brute force over
    the orders of the tied tail. Before, it was left out, so AP 1.0 here."""
    M = lambda clip, score, match: SimpleNamespace(clip=clip, score=score, match=match)
    ranking = [M("q", 0.0, True), M("a", 0.1, True), M("x", 0.2, False)]
    classes = {"q": ("walk",), "a": ("walk",), "b": ("walk",), "x": ("run",), "y": ("run",)}
    s = score_ranking(ranking, classes, "walk", own_clip="q", universe=["q", "a", "x", "b", "y", "unlabelled"])
    assert (s["ranked"], s["unranked"], s["relevant"]) == (2, 2, 2)
    assert (s["tp"], s["fp"], s["fn"], s["tn"]) == (1, 0, 1, 2)   # b is a miss, y a true negative
    tails = [[True, False], [False, True]]   # b, y in either order after a, x
    want = np.mean([average_precision([True, False] + t) for t in tails])
    assert s["ap"] == pytest.approx(want) and s["ap"] < 1.0
    assert s["random_ap"] == pytest.approx(random_average_precision(4, 2))
    assert score_ranking(ranking, classes, "walk", own_clip="q")["ap"] == 1.0   # no universe: as before


def test_evaluate_counts_a_clip_the_technique_skipped_as_a_miss(cmu, tmp_path, linked_library):
    """Through run_evaluation: a technique that cannot compute one relevant clip's features ranks
    the others as before, and that clip counts after them (it was left out of the scoring)."""
    lib = linked_library(tmp_path / "lib", ["35_01", "35_02", "35_03", "16_15", "09_12", "05_04"])
    labels = read_labels(cmu / "labels.tsv")
    queries = [q for q in read_queries(cmu / "queries.tsv") if q.name == "walk"]
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    rows = {}
    for fail in ("", "35_02"):
        tech = toy.FailsOn(fail=fail)
        index.update([tech], workers=1)
        rows[fail] = run_evaluation(index, [tech], queries, labels)["techniques"]["toy_fails"]["queries"][0]
    full, skipped = rows[""], rows["35_02"]
    assert (full["unranked"], skipped["unranked"]) == (0, 1)
    assert skipped["ranked"] + skipped["unranked"] == full["ranked"] == 5
    assert skipped["relevant"] == full["relevant"]
    # the full ranking without 35_02, then 35_02 (the toy's scores do not depend on the other clips)
    q = queries[0]
    ranked = [m for m in index.search(f"{q.clip}:{q.start}-{q.end}", toy.FailsOn(), top=None)
              if m.clip not in (q.clip, "35_02")]
    want = average_precision([q.cls in labels[m.clip].classes for m in ranked] + [q.cls in labels["35_02"].classes])
    assert skipped["ap"] == pytest.approx(want)
    was = next(m for m in full["top"] if m["clip"] == "35_02")["match"]   # a hit before, a miss now
    assert (skipped["tp"], skipped["fn"]) == (full["tp"] - was, full["fn"] + was)


def test_labels_and_queries_files(cmu, tmp_path):
    labels = read_labels(cmu / "labels.tsv")
    assert len(labels) == 95 and labels["01_03"].classes == ("climb",)
    assert labels["35_01"].frames == 358 and "walk" in labels["35_01"].classes
    queries = read_queries(cmu / "queries.tsv")
    assert [(q.name, q.clip, q.start, q.end, q.cls) for q in queries][0] == ("walk", "35_01", 1, 240, "walk")
    bad = tmp_path / "q.tsv"
    bad.write_text("query\tclip\tstart_frame\tend_frame\tclass\nwalk\t35_01\tten\t20\twalk\n")
    with pytest.raises(LabelsError, match=r"q.tsv:2: start_frame"):
        read_queries(bad)


def test_evaluation_on_the_real_library(cmu, tmp_path):
    """A whole evaluation with the toy technique: the counts must follow the labels file."""
    index = LibraryIndex(cmu / "asfamc", cache=tmp_path / "cache")
    tech = toy.ToyMean()
    index.update([tech])
    labels = read_labels(cmu / "labels.tsv")
    queries = read_queries(cmu / "queries.tsv")[:3]
    result = run_evaluation(index, [tech], queries, labels)
    rows = result["techniques"]["toy_mean"]["queries"]
    for q, row in zip(queries, rows):
        others = [c for c in labels if c != q.clip]
        assert row["ranked"] == len(others) == 94
        assert row["relevant"] == sum(q.cls in labels[c].classes for c in others)
        assert row["tp"] + row["fp"] + row["fn"] + row["tn"] == 94
        assert q.clip not in [m["clip"] for m in row["top"]]
    js, page = write_report(result, tmp_path / "out")
    data = json.loads(pathlib.Path(js).read_text())
    assert data["techniques"]["toy_mean"]["queries"][0]["query"] == "walk"
    text = pathlib.Path(page).read_text()
    # overall charts + 3 charts per technique, all inline
    assert text.count("<svg") == 4 + 3 and "<script" not in text and "http://" not in text.replace(
        'xmlns="http://www.w3.org/2000/svg"', "")
    assert "False negatives for Toy mean pose" in text and "False positives for Toy mean pose" in text


def test_svg_bars_heights_follow_values():
    svg = svg_bars("t", ["a", "b", "c"], [("s", [0.5, None, 1.0])], ymax=1.0, height=260)
    heights = [float(h) for h in re.findall(r'height="([\d.]+)" fill="#\w+"><title>', svg)]  # bars, not legend
    assert len(heights) == 2 and heights[1] == pytest.approx(2 * heights[0])
    assert "n/a" in svg


EMPTY = {"library": "lib", "clips": 0, "queries": [], "techniques": {}, "seconds": 0.0}


@pytest.mark.parametrize("name,content", [("report.json", b'{"my": "notes"}'), ("report.json", b"not json"),
                                          ("report.html", b"<html><title>My page</title></html>")])
def test_a_file_the_report_did_not_write_is_left_alone(tmp_path, name, content):
    from motion_index.indexers.evaluation.report import ReportError
    (tmp_path / name).write_bytes(content)
    with pytest.raises(ReportError, match="not an evaluation report") as err:
        write_report(EMPTY, tmp_path)
    assert err.value.path == str(tmp_path / name)
    assert (tmp_path / name).read_bytes() == content
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]       # nothing else written either


def test_an_earlier_report_is_replaced(tmp_path):
    js, page = write_report(EMPTY, tmp_path)
    again = dict(EMPTY, library="other")
    write_report(again, tmp_path)
    assert json.loads(pathlib.Path(js).read_text())["library"] == "other"
    # a report as written before the format key (the generator alone) is replaced too; a JSON with
    # only the report's keys is not (tests/test_report_format.py)
    pathlib.Path(js).write_text(json.dumps({"generator": "motion_index evaluate"} | EMPTY))
    write_report(EMPTY, tmp_path)
    assert json.loads(pathlib.Path(js).read_text())["format"] == 1



def test_a_report_interrupted_while_its_page_is_made_leaves_the_earlier_report(tmp_path, monkeypatch):
    """Ctrl-C (or a failure) while report.html was rendered came after report.json had been
    replaced: a new report.json beside the earlier run's page."""
    from motion_index.indexers.evaluation import report
    js, page = write_report(EMPTY, tmp_path)
    before = (pathlib.Path(js).read_bytes(), pathlib.Path(page).read_bytes())

    def interrupted(result):
        raise KeyboardInterrupt
    monkeypatch.setattr(report, "render_html", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_report(dict(EMPTY, library="other"), tmp_path)
    assert (pathlib.Path(js).read_bytes(), pathlib.Path(page).read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html", "report.json"]   # no temporary file

# ---- the --tables folder, checked before any indexing ---------------------------------------------

def _load_bench(name):
    import importlib.util
    path = pathlib.Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"motion_index_bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def held_out(cmu, tmp_path, linked_library, monkeypatch, capsys):
    """held_out(tables, bench=False): ``evaluate --folds 0 --tables tables`` (or
    bench/generalisation.py) on four clips of two subjects with features, in this process; returns
    (exit code, stderr, the number of builds the run started: LibraryIndex.update calls)."""
    from motion_index import cli
    lib = linked_library(tmp_path / "lib", ["02_01", "02_02", "07_01", "07_02"])
    queries = tmp_path / "queries.tsv"
    queries.write_text("query\tclip\tstart_frame\tend_frame\tclass\nw\t02_01\t1\t200\twalk\n")
    builds = []
    real = LibraryIndex.update
    monkeypatch.setattr(LibraryIndex, "update", lambda self, *a, **k: builds.append(1) or real(self, *a, **k))
    common = ["--library", lib, "--labels", cmu / "labels.tsv", "--queries", queries, "--cache", tmp_path / "cache"]

    def run(tables, bench=False):
        builds.clear()
        capsys.readouterr()
        if bench:
            code = _load_bench("generalisation").main([str(a) for a in [*common, "--methods", "features", "--sets",
                                                                        "tsv", "--tables", tables, "--compute-only"]])
        else:
            code = cli.main([str(a) for a in ["evaluate", *common, "--technique", "features", "--folds", "0",
                                              "--query-sets", "tsv", "--workers", "1", "--tables", tables,
                                              "--out", tmp_path / "out"]])
        return code, capsys.readouterr().err, len(builds)
    return run


def _one_line(err, *words):
    lines = [s for s in err.strip().splitlines() if "warning:" not in s]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


@pytest.mark.parametrize("bench", [False, True])
def test_a_file_in_the_tables_folder_that_is_not_ours_is_refused_before_any_indexing(held_out, tmp_path, bench):
    """A file at a score table's name that this program did not write is refused in one line naming
    it, before the library is indexed (before, only after the whole library had been indexed, and
    bench/generalisation.py showed a traceback); it is left as it was. A table of ours that is cut
    short is computed again (after the build) as before."""
    tables = tmp_path / "tables"
    code, err, builds = held_out(tables, bench)
    assert code == 0 and builds >= 1, err
    written = sorted(tables.glob("*.npz"))
    assert len(written) == (2 if bench else 1)   # the bench keeps the seed tables too
    from motion_index.indexers.evaluation.score_table import load_table
    for table in written:
        good, scores = table.read_bytes(), load_table(table).good
        for content in (b"my notes\n", b"", b"PK\x03\x04 not quite a zip"):
            table.write_bytes(content)
            code, err, builds = held_out(tables, bench)
            assert code == 2 and builds == 0, (code, builds, err)
            line = _one_line(err, str(table), "not a score table this program wrote", "left as it is")
            assert line.startswith("error: " if bench else "motion_index: error: ")
            assert table.read_bytes() == content
        table.write_bytes(good[: len(good) // 2])   # ours, cut short: computed again and replaced
        code, err, builds = held_out(tables, bench)
        assert code == 0 and builds >= 1 and np.array_equal(load_table(table).good, scores), err


@pytest.mark.parametrize("bench", [False, True])
def test_a_tables_folder_that_cannot_hold_the_tables_is_refused_before_any_indexing(held_out, tmp_path, bench):
    """A file, a folder under a file, and (when /sys refuses writes, as it does to a container's
    root) a folder that cannot be written: one line, exit 2, nothing indexed. Before, all but the
    first failed only after the build (bench/generalisation.py: a traceback)."""
    notes = tmp_path / "notes.txt"
    notes.write_text("a user's file\n")
    cases = [(notes, "is not a folder"), (notes / "tables", "is not a folder")]
    try:
        fd, probe = tempfile.mkstemp(dir="/sys")
        os.close(fd)
        os.unlink(probe)
    except OSError:
        cases += [("/sys", "cannot be written"), ("/sys/motion_index_tables", "cannot be written")]
    for tables, words in cases:
        code, err, builds = held_out(tables, bench)
        assert code == 2 and builds == 0, (tables, code, builds, err)
        _one_line(err, str(tables), words)
    assert notes.read_text() == "a user's file\n"


def test_tie_aware_ap_ties_equal_infinite_scores():
    """Equal infinite scores are one tied group, as equal finite ones: np.diff split them
    (inf - inf is nan), so clips a technique did not rank (-inf in the score tables) counted in
    the order they were listed. Expected values by enumerating the orders of the tied items."""
    def expected(scores, rel):
        scores, rel = list(scores), np.asarray(rel, bool)
        groups = [[i for i, s in enumerate(scores) if s == v] for v in sorted(set(scores), key=scores.index)]
        aps = [average_precision(rel[list(itertools.chain(*orders))])
               for orders in itertools.product(*(itertools.permutations(g) for g in groups))]
        return np.mean(aps)
    assert tie_aware_average_precision([-np.inf, -np.inf], [1, 0]) == pytest.approx(0.75)   # (1 + 1/2) / 2
    for scores, rel in [([0.0, 1.0, np.inf, np.inf], [0, 1, 1, 0]), ([1.0, np.inf, np.inf, np.inf], [0, 1, 0, 1]),
                        ([-np.inf, -np.inf, -np.inf, 2.0], [0, 0, 1, 1])]:
        assert tie_aware_average_precision(scores, rel) == pytest.approx(expected(scores, rel), abs=1e-12)
    # the held-out AP: a query ranks one clip; the relevant clip is among three it did not rank
    from motion_index.indexers.evaluation.folds import exact_ap
    good = np.array([[1.0, -np.inf, -np.inf, -np.inf]])
    rel = np.array([[False, True, False, False]])
    # the relevant clip at rank 2, 3 or 4 alike: (1/2 + 1/3 + 1/4) / 3 (it was 1/2, listed first)
    assert exact_ap(good, np.ones_like(rel), rel)[0] == pytest.approx((1 / 2 + 1 / 3 + 1 / 4) / 3)


LABELS_HEADER = "clip\tsubject\tframes\tfps\tcmu_description\tclasses\n"


@pytest.mark.parametrize("reader, text, words", [
    # a tab inside the description: its second half was read as the classes ("slowly")
    (read_labels, LABELS_HEADER + "07_01\t07\t316\t120\twalk\tslowly\twalk\n",
     (":2: 7 tab-separated cells, but the header has 6 columns",)),
    # the description left out: the classes were read as the description, the clip had no class
    (read_labels, LABELS_HEADER + "07_02\t07\t316\t120\twalk\n", (":2: 5 tab-separated cells", "no classes cell")),
    (read_queries, "query\tclip\tstart_frame\tend_frame\tclass\nw\t07_01\t1\t10\twalk\tjump\n",
     (":2: 6 tab-separated cells, but the header has 5 columns",)),
    # clips' classes are split at commas, so no clip could ever be relevant to this query
    (read_queries, "query\tclip\tstart_frame\tend_frame\tclass\nw\t07_01\t1\t10\twalk,run\n",
     (":2: class 'walk,run' holds a comma",)),
])
def test_rows_whose_cells_do_not_fit_the_header_are_refused(tmp_path, reader, text, words):
    path = tmp_path / "table.tsv"
    path.write_text(text)
    with pytest.raises(LabelsError) as e:
        reader(path)
    for w in words:
        assert w in str(e.value) and str(path) in str(e.value)


def test_empty_trailing_cells_and_empty_classes_are_still_read(tmp_path):
    path = tmp_path / "labels.tsv"
    path.write_text(LABELS_HEADER + "07_01\t07\t316\t120\twalk\twalk\t\t\n07_02\t07\t316\t120\tstand still\t\n")
    labels = read_labels(path)
    assert labels["07_01"].classes == ("walk",) and labels["07_02"].classes == ()
