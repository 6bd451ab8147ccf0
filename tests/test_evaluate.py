"""Evaluation measures against hand-computed values, the random baseline against enumeration,
and the report files."""

import itertools
import json
import pathlib
import re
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
    # a report from before the generator key was written (the report's own keys) is replaced too
    pathlib.Path(js).write_text(json.dumps(EMPTY))
    write_report(EMPTY, tmp_path)
    assert json.loads(pathlib.Path(js).read_text())["generator"] == "motion_index evaluate"
