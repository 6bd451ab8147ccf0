"""The command line end to end, in subprocesses, on the real shared library."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

TESTS = pathlib.Path(__file__).resolve().parent
# the CLI with the toy technique registered (tests/toy_technique.py), in a fresh interpreter
TOY_CLI = ("import sys; sys.path.insert(0, sys.argv.pop(1)); import toy_technique; toy_technique.register_toy(); "
           "from motion_index.cli import main; sys.exit(main(sys.argv[1:]))")


def run(*args, toy=False, env=None):
    cmd = [sys.executable, "-c", TOY_CLI, str(TESTS)] if toy else [sys.executable, "-m", "motion_index"]
    e = dict(os.environ, **(env or {}))
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, timeout=300, env=e)


@pytest.fixture(scope="module")
def toy_cache(cmu, tmp_path_factory):
    """The real library indexed once with the toy technique."""
    cache = tmp_path_factory.mktemp("toy_cache")
    r = run("index", "--library", cmu / "asfamc", "--technique", "toy_mean", "--cache", cache, toy=True)
    assert r.returncode == 0, r.stderr
    assert "95 clips" in r.stdout and "indexed 95 clip(s)" in r.stdout
    return cache


def _error(r, *words):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [s for s in r.stderr.strip().splitlines() if not s.startswith("motion_index: warning:")]
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_error_cases(cmu, tmp_path, toy_cache):
    lib = cmu / "asfamc"
    _error(run("search", "--library", tmp_path / "nowhere", "--technique", "toy_mean", "--query", "35_01",
               "--cache", tmp_path / "c", toy=True), "library folder not found", "nowhere")
    (tmp_path / "empty").mkdir()
    _error(run("index", "--library", tmp_path / "empty", "--technique", "toy_mean", "--cache", tmp_path / "c",
               toy=True), "no .amc or .bvh files", "empty")
    broken = tmp_path / "broken" / "07"
    broken.mkdir(parents=True)
    (broken / "07.asf").write_bytes((lib / "07" / "07.asf").read_bytes())
    (broken / "07_12.amc").write_bytes((cmu / "broken" / "07_12_truncated.amc").read_bytes())
    _error(run("index", "--library", broken.parent, "--technique", "toy_mean", "--cache", tmp_path / "c2",
               toy=True), "no readable clip", "07_12.amc:7352", "truncated")
    _error(run("search", "--library", lib, "--technique", "toy_mean", "--query", "99_99", "--cache", toy_cache,
               toy=True), "99_99", "not in the library")
    for query in ("35_0\n2", "35_01\n:1-10", "35_01:\u0661-\u0663"):   # a line break inside was exit 70
        _error(run("search", "--library", lib, "--technique", "toy_mean", "--query", query, "--cache", toy_cache,
                   toy=True), "not in the library")
    _error(run("search", "--library", lib, "--technique", "toy_mean", "--query", "35_01:300-400",
               "--cache", toy_cache, toy=True), "300-400", "outside clip 35_01", "1-358")
    _error(run("search", "--library", lib, "--technique", "no_such", "--query", "35_01", "--cache", toy_cache),
           "unknown technique 'no_such'")
    _error(run("search", "--library", lib, "--technique", "toy_mean", "--query", "35_01", "--joints", "tail",
               "--cache", toy_cache, toy=True), "tail")
    _error(run("index", "--library", lib, "--technique", "toy_mean", "--param", "nope=1", "--cache", toy_cache,
               toy=True), "unknown parameter", "nope")


def test_index_twice_reuses_everything(cmu, toy_cache):
    r = run("index", "--library", cmu / "asfamc", "--technique", "toy_mean", "--cache", toy_cache, toy=True)
    assert r.returncode == 0, r.stderr
    assert "indexed 0 clip(s), reused 95" in r.stdout


def test_search_json_with_toy(cmu, toy_cache):
    r = run("search", "--library", cmu / "asfamc", "--technique", "toy_mean", "--query", "35_01:1-240",
            "--top", "5", "--json", "--cache", toy_cache, toy=True)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["query"] == "35_01:1-240" and out["technique"] == "toy_mean"
    ms = out["matches"]
    assert len(ms) == 5 and [m["score"] for m in ms] == sorted(m["score"] for m in ms)
    for m in ms:
        assert set(m) >= {"clip", "path", "score", "match", "start", "end"}
        assert pathlib.Path(m["path"]).name == m["clip"] + ".amc" and 1 <= m["start"] <= m["end"]
    table = run("search", "--library", cmu / "asfamc", "--technique", "toy_mean", "--query", "35_01",
                "--top", "3", "--cache", toy_cache, toy=True)
    assert table.returncode == 0 and len(table.stdout.strip().splitlines()) == 2 + 3


def test_evaluate_and_bench_pairs(cmu, tmp_path, toy_cache):
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "toy_mean", "--labels", cmu / "labels.tsv",
            "--queries", cmu / "queries.tsv", "--out", tmp_path / "report", "--cache", toy_cache, toy=True)
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert [q["query"] for q in data["techniques"]["toy_mean"]["queries"]] == \
        [line.split("\t")[0] for line in (cmu / "queries.tsv").read_text().splitlines()[1:] if line.strip()]
    assert "<svg" in (tmp_path / "report" / "report.html").read_text()
    # a user's own report.json in the --out folder is refused before the run, and left as it was
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.json").write_text("my notes")
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "toy_mean", "--labels", cmu / "labels.tsv",
            "--queries", cmu / "queries.tsv", "--out", mine, "--cache", toy_cache, toy=True)
    assert r.returncode != 0 and f"{mine / 'report.json'}: not an evaluation report" in r.stderr
    assert "Traceback" not in r.stderr and (mine / "report.json").read_text() == "my notes"
    assert not (mine / "report.html").exists()
    r = run("bench-pairs", "--library", cmu / "asfamc", "--technique", "toy_mean", "--cache", toy_cache,
            "--json", toy=True)
    assert r.returncode == 0, r.stderr
    assert "100 ordered pairs" in r.stdout and "toy_mean" in r.stdout
    rows = json.loads(r.stdout[r.stdout.index("["):])
    assert rows[0]["pairs"] == 100 and rows[0]["seconds"] > 0


def test_search_with_a_real_technique(cmu, tmp_path):
    from motion_index.indexers import TECHNIQUES, load_all
    load_all()
    name = next((n for n in ("features", "dtw_3d") if n in TECHNIQUES), None)
    if name is None:
        pytest.skip("no fast technique module present yet")
    r = run("search", "--library", cmu / "asfamc", "--technique", name, "--query", "35_01:1-240", "--top", "0",
            "--json", "--cache", tmp_path / "cache")
    assert r.returncode == 0, r.stderr
    ms = json.loads(r.stdout)["matches"]
    assert len(ms) == 95 and len({m["clip"] for m in ms}) == 95  # every clip ranked once


def test_evaluate_on_subject_folds(cmu, tmp_path, toy_cache):
    """``evaluate --folds``: the held-out rows are in report.json; a ranking's AP does not depend
    on the folds, so its held-out mean AP on queries.tsv equals the plain evaluation's (two
    separate code paths: LibraryIndex.search per query and the score tables)."""
    args = ["evaluate", "--library", cmu / "asfamc", "--technique", "toy_mean", "--labels", cmu / "labels.tsv",
            "--queries", cmu / "queries.tsv", "--cache", toy_cache, "--folds", "3", "--query-sets", "tsv,clips",
            "--tables", tmp_path / "tables"]
    r = run(*args, "--out", tmp_path / "a", toy=True)
    assert r.returncode == 0, r.stderr
    assert "held out: 18 subjects in 3 folds" in r.stdout
    data = json.loads((tmp_path / "a" / "report.json").read_text())
    held = data["heldout"]
    assert len(held["folds"]) == 3 and sorted(sum(held["folds"], [])) == sorted({l.split("\t")[1] for l in
           (cmu / "labels.tsv").read_text().splitlines()[1:] if l.strip()})
    row = next(x for x in held["rows"] if x["label"] == "toy_mean")
    assert row["heldout"]["tsv"]["map"] == pytest.approx(data["techniques"]["toy_mean"]["overall"]["map"])
    assert 0 <= row["heldout"]["clips"]["xmap"] <= 1 and len(row["chosen"]) == 3
    assert list((tmp_path / "tables").glob("*.npz"))
    again = run(*args, "--out", tmp_path / "b", toy=True)  # from the kept tables: the same figures
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "b" / "report.json").read_text())["heldout"]["rows"] == held["rows"]
    _error(run(*args[:-4], "--folds", "1", "--out", tmp_path / "c", toy=True), "--folds")


def test_evaluate_refuses_an_out_that_is_a_file_before_it_indexes(cmu, tmp_path):
    out = tmp_path / "report"
    out.write_text("a user's file\n")
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", cmu / "queries.tsv", "--out", out, "--cache", cache)
    _error(r, str(out), "is not a folder")
    assert out.read_text() == "a user's file\n" and not cache.exists()   # refused before any indexing


def test_json_nested_past_the_stack_or_too_long_is_one_line(cmu, tmp_path):
    """JSON a user gives or leaves where the program looks: a --param value, a report.json in --out,
    a cache folder's marker. Nested thousands deep it raised RecursionError, 5000 digits a ValueError
    json does not call a decode error: each exit 70 (internal error), now one line, exit 2."""
    lib, nested = cmu / "asfamc", "[" * 5000 + "]" * 5000
    _error(run("search", "--library", lib, "--technique", "features", "--param", f"care={nested}",
               "--query", "35_01", "--cache", tmp_path / "c"), "--param care: nested too deeply")
    _error(run("search", "--library", lib, "--technique", "dtw_3d", "--param", "rho=" + "9" * 5000,
               "--query", "35_01", "--cache", tmp_path / "c"), "--param rho: a number too long to read")
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text(nested)
    _error(run("evaluate", "--library", lib, "--technique", "features", "--labels", cmu / "labels.tsv",
               "--queries", cmu / "queries.tsv", "--out", out, "--cache", tmp_path / "c"),
           "report.json: not an evaluation report")
    assert (out / "report.json").read_text() == nested and not (tmp_path / "c").exists()
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "motion_index-cache.json").write_text(nested)
    _error(run("index", "--library", lib, "--technique", "features", "--cache", cache),
           "marker file motion_index-cache.json is unreadable")
    assert os.listdir(cache) == ["motion_index-cache.json"]


def _tsv(path, header, rows):
    path.write_text("\t".join(header) + "\n" + "".join("\t".join(map(str, r)) + "\n" for r in rows))
    return path


QUERY_HEADER = ("query", "clip", "start_frame", "end_frame", "class")


@pytest.mark.parametrize("rows, words", [
    ([("w", "07_01", 1, 100, "walk"), ("w", "05_03", 1, 100, "dance_ballet")], ":3: query 'w' is named on line 2"),
    ([("", "07_01", 1, 100, "walk"), ("", "07_01", 50, 150, "walk")], ":3: query '07_01' is named on line 2"),
    ([("w", "07_01", 1, 100, "")], ":2: empty class"),
    ([("w", "07_01", "１", 100, "walk")], ":2: start_frame and end_frame must be whole numbers (digits 0-9)"),
    ([("w", "07_01", 1, 99999, "walk")], ":2: query w: frame range 1-99999 is outside clip 07_01"),
])
def test_evaluate_refuses_bad_queries_naming_the_line_before_it_indexes(cmu, tmp_path, rows, words):
    """Two queries of one name were searched as one (the second's segment for both): AP 0.71
    instead of 1.0 without a word."""
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, rows)
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", tmp_path / "out", "--cache", cache)
    _error(r, str(queries) + words)
    assert not cache.exists()


def test_evaluate_refuses_a_clip_labelled_twice(cmu, tmp_path):
    text = (cmu / "labels.tsv").read_text().splitlines()
    labels = tmp_path / "labels.tsv"
    labels.write_text("\n".join(text + [text[3].replace("walk", "run")]) + "\n")
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "features", "--labels", labels,
            "--queries", cmu / "queries.tsv", "--out", tmp_path / "out", "--cache", tmp_path / "cache")
    _error(r, f"{labels}:{len(text) + 1}: clip {text[3].split()[0]} is labelled on line 4 too")


def test_evaluate_warns_of_unlabelled_clips_and_classes_no_clip_has(cmu, tmp_path, toy_cache):
    head, *rows = (cmu / "labels.tsv").read_text().splitlines()
    labels = tmp_path / "labels.tsv"
    labels.write_text("\n".join([head] + [r for r in rows if not r.startswith("35_")]) + "\n")
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "07_01", 1, 100, "walk"),
                                                             ("x", "07_01", 1, 100, "Walk")])
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "toy_mean", "--labels", labels,
            "--queries", queries, "--out", tmp_path / "out", "--cache", toy_cache, toy=True)
    assert r.returncode == 0, r.stderr
    assert f"21 of 95 library clips have no row in {labels}" in r.stderr
    assert "query x: no other labelled clip of the library has class 'Walk'" in r.stderr
    assert "query w:" not in r.stderr


@pytest.mark.parametrize("extra, words", [
    (("--folds", "1"), "--folds must be 0 (leave one subject out) or 2 to 18"),
    (("--folds", "-1"), "--folds must be 0 (leave one subject out) or 2 to 18"),
    (("--folds", "99"), "--folds must be 0 (leave one subject out) or 2 to 18"),
    (("--folds", "3", "--query-sets", "tsv,clip"), "unknown query set(s) clip; choose from tsv, clips, windows"),
])
def test_evaluate_refuses_bad_folds_before_it_indexes(cmu, tmp_path, extra, words):
    """Checked only after the whole main evaluation ran, which then went to waste."""
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", cmu / "queries.tsv", "--out", tmp_path / "out", "--cache", cache, *extra)
    _error(r, words)
    assert not cache.exists() and not (tmp_path / "out").exists()


def test_evaluate_refuses_a_labels_file_without_rows(cmu, tmp_path):
    """A header-only labels.tsv ran to exit 0 with every figure n/a."""
    labels = _tsv(tmp_path / "labels.tsv", ("clip", "subject", "frames", "fps", "cmu_description", "classes"), [])
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", cmu / "asfamc", "--technique", "features", "--labels", labels,
            "--queries", cmu / "queries.tsv", "--out", tmp_path / "out", "--cache", cache)
    _error(r, f"{labels}: no labelled clips")
    assert not cache.exists()


def test_search_warns_of_each_clip_it_leaves_out(cmu, tmp_path):
    """A clip that cannot be read was left out of the ranking without a word (index listed it)."""
    lib = tmp_path / "lib" / "07"
    lib.mkdir(parents=True)
    for f in ("07.asf", "07_01.amc", "07_02.amc"):
        (lib / f).symlink_to(cmu / "asfamc" / "07" / f)
    (lib / "07_12.amc").write_bytes((cmu / "broken" / "07_12_truncated.amc").read_bytes())
    args = ("search", "--library", lib.parent, "--technique", "toy_mean", "--query", "07_01", "--top", "0",
            "--cache", tmp_path / "cache")
    for extra in ((), ("--json",), ()):   # the last one from the catalogue's record of the failure
        r = run(*args, *extra, toy=True)
        assert r.returncode == 0, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"motion_index: warning: skipped {lib / '07_12.amc'}:7352: ") and "truncated" in line
        if extra:
            assert sorted(m["clip"] for m in json.loads(r.stdout)["matches"]) == ["07_01", "07_02"]
        else:
            assert "(2 shown)" in r.stdout


def test_evaluate_folds_need_two_labelled_subjects(cmu, tmp_path):
    lib = tmp_path / "lib"
    (lib / "07").mkdir(parents=True)
    for f in ("07.asf", "07_01.amc", "07_02.amc", "07_03.amc"):
        (lib / "07" / f).symlink_to(cmu / "asfamc" / "07" / f)
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "07_01", 1, 100, "walk")])
    r = run("evaluate", "--library", lib, "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0")
    _error(r, "--folds needs labelled clips of at least 2 subjects", "has 1 (07)")


def test_evaluate_folds_of_a_tiny_library_with_every_technique(cmu, tmp_path):
    """Two subjects, three clips, one query: a training fold without queries has no feedback seed
    to pick (before: "attempt to get argmax of an empty sequence")."""
    lib = tmp_path / "lib"
    for subject, clips in (("02", ("02_01", "02_02")), ("09", ("09_06",))):
        (lib / subject).mkdir(parents=True)
        for f in (f"{subject}.asf",) + tuple(f"{c}.amc" for c in clips):
            (lib / subject / f).symlink_to(cmu / "asfamc" / subject / f)
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 200, "walk")])
    r = run("evaluate", "--library", lib, "--technique", "all", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "held out: 2 subjects in 2 folds" in r.stdout


def _library_with_a_bad_clip(cmu, lib, clips, bad):
    """A library of links to the shared ``clips`` (and their ASFs), with the labelled ``bad`` clip
    truncated inside a frame."""
    for c in clips + (bad,):
        subject = c.split("_")[0]
        (lib / subject).mkdir(parents=True, exist_ok=True)
        if not (lib / subject / f"{subject}.asf").exists():
            (lib / subject / f"{subject}.asf").symlink_to(cmu / "asfamc" / subject / f"{subject}.asf")
        if c != bad:
            (lib / subject / f"{c}.amc").symlink_to(cmu / "asfamc" / subject / f"{c}.amc")
    path = lib / bad.split("_")[0] / f"{bad}.amc"
    path.write_bytes((cmu / "asfamc" / bad.split("_")[0] / f"{bad}.amc").read_bytes()[:30000])
    return path


def test_evaluate_folds_leave_out_the_clip_the_build_skipped(cmu, tmp_path):
    """A labelled clip that cannot be read is skipped by the build and by the held-out tables
    alike (before, the tables read it again and the command failed on it after the main
    evaluation); labels.tsv rows of clips not in the library are left out of both."""
    bad = _library_with_a_bad_clip(cmu, tmp_path / "lib", ("02_01", "02_02", "07_01", "09_06"), "07_02")
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 200, "walk")])
    r = run("evaluate", "--library", tmp_path / "lib", "--technique", "dtw_3d", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "motion_index: error" not in r.stderr
    said = [line for line in (r.stdout + r.stderr).splitlines() if str(bad) in line]
    assert len(said) == 1 and f"skipped {bad}:1167: " in said[0] and "truncated" in said[0], said
    held = json.loads((tmp_path / "out" / "report.json").read_text())["heldout"]
    assert held["folds"] == [["02"], ["07"], ["09"]] and held["rows"]
    assert "held out: 3 subjects in 3 folds" in r.stdout


def test_evaluate_folds_count_the_subjects_the_build_indexed(cmu, tmp_path):
    """A subject whose only labelled clip cannot be read is no subject to hold out: with one
    left, one line says so before the evaluation (before, the tables read the clip again and
    failed on it after the evaluation)."""
    _library_with_a_bad_clip(cmu, tmp_path / "lib", ("02_01", "02_02"), "09_06")
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 200, "walk")])
    r = run("evaluate", "--library", tmp_path / "lib", "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0",
            "--workers", "1")
    _error(r, "--folds needs labelled clips of at least 2 subjects", "readable clips have 1 (02)")
    assert not (tmp_path / "out").exists()


def test_evaluate_folds_of_a_bvh_library(cmu, tmp_path):
    """A library of BVH files is evaluated on folds as it is indexed: its clips are read as BVH
    (before, the held-out tables read a BVH file as an ASF: "text before the first section")."""
    lib = tmp_path / "lib"
    lib.mkdir()
    for c in ("07_01", "07_02", "02_01"):
        (lib / f"{c}.bvh").symlink_to(cmu / "bvh" / f"{c}.bvh")
    labels = _tsv(tmp_path / "labels.tsv", ("clip", "subject", "frames", "fps", "cmu_description", "classes"),
                  [("07_01", "07", 316, 120, "walk", "walk"), ("07_02", "07", 316, 120, "walk", "walk"),
                   ("02_01", "02", 298, 120, "walk", "walk")])
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "07_01", 10, 100, "walk")])
    r = run("evaluate", "--library", lib, "--technique", "features", "--labels", labels, "--queries", queries,
            "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "held out: 2 subjects in 2 folds" in r.stdout


def test_a_bug_is_reported_as_an_internal_error_not_as_the_users_mistake(tmp_path, monkeypatch, capsys):
    """A plain ValueError from inside (numpy's, say) is not the user's error: the CLI prints the
    traceback and says it is an internal error, with its own exit code; a user error stays one
    line with exit code 2."""
    from motion_index import cli

    def broken(*a, **k):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(cli, "LibraryIndex", broken)
    code = cli.main(["index", "--library", str(tmp_path), "--technique", "dtw_3d", "--cache", str(tmp_path / "cache")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_INTERNAL != cli.EXIT_USAGE
    assert "Traceback" in err and "internal error" in err and "broadcast" in err
    monkeypatch.undo()
    code = cli.main(["search", "--library", str(tmp_path / "nothing"), "--query", str(tmp_path / "missing.amc")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


# ---- output that cannot be written ----------------------------------------------------------------

def _command(cmu, tmp_path, linked_library, command):
    """``command``'s arguments on a two-clip library (features, one worker)."""
    lib = linked_library(tmp_path / "lib", ["07_01", "07_02"])
    common = ["--library", lib, "--technique", "features", "--cache", tmp_path / "cache", "--workers", "1"]
    return [str(a) for a in {
        "index": ["index", *common],
        "search": ["search", *common, "--query", "07_01"],
        "evaluate": ["evaluate", *common, "--labels", cmu / "labels.tsv", "--queries",
                     _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "07_01", 1, 100, "walk")]),
                     "--out", tmp_path / "out"],
        "bench-pairs": ["bench-pairs", *common, "--clips", "07_01,07_02"],
        "demo": ["demo", "--no-search", "--clips", "07_01", "--out", tmp_path / "demo.blend"],
    }[command]]


def _unbuffered(flag):
    env = dict(os.environ)
    env.pop("PYTHONUNBUFFERED", None)
    return dict(env, PYTHONUNBUFFERED="1") if flag else env


@pytest.mark.parametrize("command", ["index", "search", "evaluate", "bench-pairs", "demo"])
def test_a_closed_stdout_is_refused_in_one_line_before_any_work(cmu, tmp_path, linked_library, command):
    """``... >&-``: Python sets sys.stdout to None and print() drops everything, so every command
    gave exit 0 with its output lost; now one line and exit 2, before anything is written."""
    args = _command(cmu, tmp_path, linked_library, command)
    r = subprocess.run([sys.executable, "-m", "motion_index", *args], stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, timeout=300, preexec_fn=lambda: os.close(1))
    _error(r, "standard output is closed")
    assert "Traceback" not in r.stderr
    assert not any((tmp_path / p).exists() for p in ("cache", "out", "demo.blend"))


@pytest.mark.parametrize("args", [["search", "--library", "/nonexistent/lib", "--query", "35_01"],
                                  ["search", "--library", "/nonexistent/lib"]])   # ours; argparse's
def test_a_closed_stderr_never_sends_an_error_to_stdout(args):
    """``... 2>&-``: an error message went to stdout (print and argparse write to stdout when
    sys.stderr is None), mixing with a script's data; now it is lost, and the exit code says it."""
    r = subprocess.run([sys.executable, "-m", "motion_index", *args], stdout=subprocess.PIPE,
                       stderr=subprocess.DEVNULL, text=True, timeout=120, preexec_fn=lambda: os.close(2))
    assert r.returncode == 2 and r.stdout == ""


@pytest.mark.parametrize("unbuffered", [False, True])
@pytest.mark.parametrize("command", ["index", "search", "evaluate"])
def test_a_closed_pipe_ends_the_command_quietly_and_non_zero(cmu, tmp_path, linked_library, command, unbuffered):
    """``... | head -c0``: the reader has gone before the output. Before, exit 120 and Python's
    "Exception ignored ... BrokenPipeError" (buffered stdout) or exit 2 and "error: [Errno 32]
    Broken pipe" (PYTHONUNBUFFERED); now nothing on stderr and exit 141, as a tool SIGPIPE stopped."""
    args = _command(cmu, tmp_path, linked_library, command)
    p = subprocess.Popen([sys.executable, "-m", "motion_index", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=_unbuffered(unbuffered))
    p.stdout.close()   # before the child has started Python: its first write meets no reader
    err = p.communicate(timeout=300)[1].decode()
    assert p.returncode == 141 and err == "", (p.returncode, err)


HELP = [["--help"], ["-h"], ["search", "--help"], ["evaluate", "-h"], ["demo", "--help"]]


@pytest.mark.parametrize("unbuffered", [False, True])
@pytest.mark.parametrize("args", HELP)
def test_help_on_a_closed_pipe_ends_quietly_and_non_zero(args, unbuffered):
    """``--help | head -c0``: argparse drops a failed write of its help and exits 0, so with
    PYTHONUNBUFFERED (the write meets the closed pipe inside argparse) the help was lost with exit
    0; now exit 141 and nothing on stderr, as every other command's output."""
    p = subprocess.Popen([sys.executable, "-m", "motion_index", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=_unbuffered(unbuffered))
    p.stdout.close()
    err = p.communicate(timeout=120)[1].decode()
    assert p.returncode == 141 and err == "", (p.returncode, err)


@pytest.mark.parametrize("args", HELP)
def test_help_on_a_closed_stdout_is_one_line(args):
    r = subprocess.run([sys.executable, "-m", "motion_index", *args], stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True, timeout=120, preexec_fn=lambda: os.close(1))
    _error(r, "standard output is closed")


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("unbuffered", [False, True])
@pytest.mark.parametrize("args", HELP)
def test_help_on_a_full_disk_is_one_line(args, unbuffered):
    """Before (PYTHONUNBUFFERED): exit 0, the help lost without a word."""
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "motion_index", *args], stdout=full, stderr=subprocess.PIPE,
                           text=True, timeout=120, env=_unbuffered(unbuffered))
    _error(r, "No space left on device")


def test_help_to_a_stdout_closed_in_the_process_is_one_line(monkeypatch, capsys):
    """A stdout closed inside the process: argparse's write raised ValueError, a traceback."""
    import io
    from motion_index import cli
    closed = io.StringIO()
    closed.close()
    monkeypatch.setattr(sys, "stdout", closed)
    code = cli.main(["search", "--help"])
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "standard output" in err
    assert cli.main(["--help"]) == 0 and "usage: motion_index" in capsys.readouterr().out


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("unbuffered", [False, True])
def test_a_full_disk_under_stdout_is_one_line(cmu, tmp_path, linked_library, unbuffered):
    """Before (buffered stdout): exit 120 and Python's "Exception ignored ... OSError" lines."""
    args = _command(cmu, tmp_path, linked_library, "search")
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "motion_index", *args], stdout=full, stderr=subprocess.PIPE,
                           text=True, timeout=300, env=_unbuffered(unbuffered))
    _error(r, "No space left on device")
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr


# ---- a file at a score table's name in --tables ----------------------------------------------------

def test_evaluate_tables_replace_a_damaged_table_and_leave_a_file_they_did_not_write(cmu, tmp_path, linked_library):
    """A table that does not check out is computed again and replaced when it is in the form the
    program writes (np.savez, clips.npy first); any other file at its name is refused in one line
    naming it and left as it was. Before, such files gave a TypeError traceback (exit 70), were
    read as scores, or were overwritten."""
    from motion_index.indexers.evaluation.score_table import load_table
    lib = linked_library(tmp_path / "lib", ["02_01", "02_02", "07_01", "07_02"])
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 200, "walk")])
    args = ["evaluate", "--library", lib, "--technique", "toy_mean", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--cache", tmp_path / "cache", "--folds", "0", "--query-sets", "tsv",
            "--workers", "1", "--tables", tmp_path / "tables"]
    r = run(*args, "--out", tmp_path / "out", toy=True)
    assert r.returncode == 0, r.stderr
    (table,) = (tmp_path / "tables").glob("*.npz")
    good = load_table(table)
    rows = json.loads((tmp_path / "out" / "report.json").read_text())["heldout"]["rows"]
    seg = np.array([[s.qid, s.clip, str(s.start), str(s.end)] for s in good.segments])
    ours = dict(clips=np.array(good.clips), segments=seg, good=good.good, match=good.match,
                seconds=np.array(1.0), technique=np.array(good.technique))
    for bad in (dict(good=good.good.astype(str)), dict(match=good.good), dict(seconds=np.array([1.0, 2.0])),
                dict(segments=seg[:, 0]), dict(clips=np.array(good.clips[:-1])), dict(good=good.good[:, :1])):
        np.savez(table, **(ours | bad))
        r = run(*args, "--out", tmp_path / "out", toy=True)
        assert r.returncode == 0 and "Traceback" not in r.stderr, (list(bad), r.stderr)
        assert np.array_equal(load_table(table).good, good.good)   # computed again and replaced
        assert json.loads((tmp_path / "out" / "report.json").read_text())["heldout"]["rows"] == rows
    np.save(tmp_path / "array.npy", good.good)
    npy = (tmp_path / "array.npy").read_bytes()
    for content in (b"my notes\n", b"", npy, b"PK\x03\x04 not quite a zip"):
        table.write_bytes(content)
        r = run(*args, "--out", tmp_path / "out", toy=True)
        _error(r, str(table), "not a score table this program wrote", "left as it is")
        assert "Traceback" not in r.stderr and table.read_bytes() == content


def test_evaluate_folds_leave_out_a_query_of_an_unlabelled_clip(cmu, tmp_path, linked_library):
    """A query of a clip without a labels row has no subject to be held out with: it is left out of
    the held-out tsv set with a warning naming its line (before: ``KeyError: '02_02'``, exit 70,
    after the whole main evaluation); the main evaluation still scores it."""
    lib = linked_library(tmp_path / "lib", ("02_01", "02_02", "07_01", "07_02", "09_06"))
    head, *rows = (cmu / "labels.tsv").read_text().splitlines()
    labels = tmp_path / "labels.tsv"
    labels.write_text("\n".join([head] + [r for r in rows if not r.startswith("02_02\t")]) + "\n")
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 200, "walk"),
                                                             ("x", "02_02", 1, 200, "walk")])
    r = run("evaluate", "--library", lib, "--technique", "features", "--labels", labels, "--queries", queries,
            "--out", tmp_path / "out", "--cache", tmp_path / "cache", "--folds", "0", "--query-sets", "tsv,clips",
            "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert f"warning: {queries}:3: query x: clip 02_02 has no row in {labels}" in r.stderr
    assert "held out: 3 subjects in 3 folds" in r.stdout
    data = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [q["query"] for q in data["techniques"]["features"]["queries"]] == ["w", "x"]
    row = next(x for x in data["heldout"]["rows"] if x["label"] == "features")
    assert row["heldout"]["tsv"]["units"] == 1   # w only


def test_evaluate_refuses_labels_of_no_library_clip_before_it_indexes(cmu, tmp_path, linked_library):
    """labels.tsv rows of other clips only (another library, ids written otherwise): every figure was
    n/a, with exit 0."""
    lib = linked_library(tmp_path / "lib", ("02_01", "07_01"))
    labels = _tsv(tmp_path / "labels.tsv", ("clip", "classes"), [("2_1", "walk"), ("7_1", "walk")])
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 100, "walk")])
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", lib, "--technique", "features", "--labels", labels, "--queries", queries,
            "--out", tmp_path / "out", "--cache", cache)
    _error(r, f"{labels}: none of its 2 labelled clips (2_1, 7_1) is in the library {lib}")
    assert not cache.exists() and not (tmp_path / "out").exists()


def test_evaluate_refuses_an_out_that_cannot_be_made_before_it_indexes(cmu, tmp_path, linked_library):
    """An --out inside a file was found only when the report was written, after the whole run."""
    lib = linked_library(tmp_path / "lib", ("02_01", "07_01"))
    queries = _tsv(tmp_path / "queries.tsv", QUERY_HEADER, [("w", "02_01", 1, 100, "walk")])
    notes = tmp_path / "notes.txt"
    notes.write_text("mine\n")
    cache = tmp_path / "cache"
    r = run("evaluate", "--library", lib, "--technique", "features", "--labels", cmu / "labels.tsv",
            "--queries", queries, "--out", notes / "report", "--cache", cache)
    _error(r, f"{notes / 'report'}: cannot be made: {notes} is not a folder")
    assert not cache.exists() and notes.read_text() == "mine\n"


@pytest.mark.parametrize("clips, words", [
    ("", "--clips is empty"),   # ran the ten default clips without a word
    (" , ", "--clips is empty"),
    ("35_01,,07_01", "has an empty clip name"),   # was "not in the library" followed by nothing
    ("35_01,", "has an empty clip name"),
    ("35_01,07_01,35_01", "--clips names 35_01 twice"),
])
def test_bench_pairs_refuses_empty_or_repeated_clip_names(cmu, tmp_path, clips, words):
    cache = tmp_path / "cache"
    r = run("bench-pairs", "--library", cmu / "asfamc", "--technique", "features", "--clips", clips,
            "--cache", cache)
    _error(r, words)
    assert not cache.exists()


def test_bench_pairs_clip_names_may_have_spaces_around_them(cmu, tmp_path, linked_library):
    lib = linked_library(tmp_path / "lib", ("02_01", "07_01"))
    r = run("bench-pairs", "--library", lib, "--technique", "features", "--clips", "02_01, 07_01",
            "--cache", tmp_path / "cache")
    assert r.returncode == 0, r.stderr   # " 07_01" was "not in the library"
    assert "2 clips (02_01, 07_01), 4 ordered pairs" in r.stdout
