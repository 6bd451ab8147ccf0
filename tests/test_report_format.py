"""report.json carries its generator and format: a JSON that merely has the report's keys, or a
report of another format, is neither read as a report nor replaced by one."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from motion_index.indexers.evaluation.report import ReportError, read_report, write_report

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULT = {"library": "lib", "clips": 2, "seconds": 0.5,
          "queries": [{"name": "w", "clip": "07_01", "start": 1, "end": 10, "class": "walk"}],
          "techniques": {"toy": {"title": "Toy", "params": {}, "index_seconds": 0.1,
                                 "overall": {"map": 0.5, "random_map": 0.25, "thesis_fp_ratio": 0.0,
                                             "thesis_fn_ratio": 0.5, "precision": 1.0, "recall": 0.5,
                                             "f1": 2 / 3, "seconds": 0.01},
                                 "queries": [{"query": "w", "ap": 0.5, "random_ap": 0.25, "matched": 1,
                                              "relevant": 2}]}}}
LOOKALIKE = {"library": "mine", "clips": 3, "queries": [], "techniques": {}}   # the keys alone


def table(path):
    """tools/report_table.py on ``path``: (exit code, stdout, stderr)."""
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "report_table.py"), str(path)], capture_output=True,
                       text=True, env=os.environ.copy(), timeout=120)
    return r.returncode, r.stdout, r.stderr


def test_a_written_report_names_its_format_and_is_read_back(tmp_path):
    js, _ = write_report(RESULT, tmp_path)
    raw = json.loads(pathlib.Path(js).read_text())
    assert raw["generator"] == "motion_index evaluate" and raw["format"] == 1
    assert read_report(js)["techniques"]["toy"]["overall"]["map"] == 0.5
    code, out, err = table(js)
    assert code == 0, err
    assert "| toy | 0.500 | **0.500** |" in out


def test_a_report_of_the_code_before_the_format_key_is_still_read(tmp_path):
    path = tmp_path / "report.json"
    path.write_text(json.dumps({"generator": "motion_index evaluate"} | RESULT))
    assert read_report(path)["library"] == "lib"
    write_report(dict(RESULT, library="new"), tmp_path)   # and replaced
    assert read_report(path)["library"] == "new"


@pytest.mark.parametrize("content, words", [
    (LOOKALIKE, 'not an evaluation report (no "generator": "motion_index evaluate"'),
    ({"generator": "someone else"} | LOOKALIKE, "not an evaluation report"),
    ({"generator": "motion_index evaluate", "format": 2} | LOOKALIKE, "report of format 2, which this version"),
    ({"generator": "motion_index evaluate", "format": "1"} | LOOKALIKE, "report of format '1'"),
    ([LOOKALIKE], "not an evaluation report"),
])
def test_a_json_that_is_not_a_report_of_this_format_is_refused(tmp_path, content, words):
    path = tmp_path / "report.json"
    text = json.dumps(content)
    path.write_text(text)
    with pytest.raises(ReportError) as e:
        read_report(path)
    assert e.value.path == str(path) and words in e.value.reason, e.value.reason
    with pytest.raises(ReportError) as e:   # nor replaced by a new report
        write_report(RESULT, tmp_path)
    assert e.value.path == str(path) and words in e.value.reason and "not replaced" in e.value.reason
    assert path.read_text() == text and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    code, out, err = table(path)
    assert code == 2 and out == "" and f"{path}: " in err and words in err and "Traceback" not in err


def test_text_that_is_not_json_and_a_fifo_are_refused(tmp_path):
    path = tmp_path / "report.json"
    path.write_text("my notes")
    with pytest.raises(ReportError, match="not an evaluation report"):
        read_report(path)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(ReportError, match="not a regular file"):
        read_report(fifo)
