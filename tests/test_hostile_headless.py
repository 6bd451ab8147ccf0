"""Defects found by a probe of the command line and the library API (headless): a reader upgrade
that never reread a clip it once refused, a clip changed while a build ran whose features were
kept under its old content, clip ids of an .amc beside a .bvh that no query could name, a labels
file with a column named twice, and the demo's tracebacks."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.library import index as index_mod
from motion_index.indexers.library.index import LibraryError, LibraryIndex
from motion_index.indexers.library.labels import LabelsError, read_labels, read_queries
from motion_index.io_amc import load_clip
from motion_index.io_amc.errors import printable

import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)
from motion_index_test_library import make_library  # noqa: E402  (tests/library_copies.py)


@pytest.fixture
def tech():
    return toy.ToyMean()


def test_a_clip_refused_by_an_older_reader_is_read_again_after_an_upgrade(cmu, tmp_path, monkeypatch, tech):
    """The build remembers clips that failed to read by their files' stats only, so a reader that
    now takes the file (an upgrade: the code digest changes) still skipped it with the old
    reader's reason until the file itself changed."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_01"]})
    shutil.copyfile(cmu / "broken" / "07_12_truncated.amc", lib / "07" / "07_12.amc")
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    first = index.update([tech], workers=1)
    assert first.clips == 1 and any("07_12" in str(s) and "truncated" in str(s) for s in first.skipped)
    # the "new reader": keeps the complete frames of a truncated file, under a new code digest
    monkeypatch.setattr(index_mod, "code_version", lambda: "0123456789abcdef", raising=False)
    monkeypatch.setattr(index_mod, "load_clip", lambda amc, *a, **k: load_clip(amc, *a, keep_complete=True, **k))
    again = LibraryIndex(str(lib), cache=str(tmp_path / "cache")).update([tech], workers=1)
    assert "07_12" in again.computed and not again.skipped, again.summary()


@pytest.mark.parametrize("workers", [1, 2])
def test_a_clip_changed_during_the_build_is_not_stored_under_its_old_content(cmu, tmp_path, monkeypatch,
                                                                             tech, workers):
    """A build hashes every clip first and reads them later (minutes later in a big library). A
    clip edited in between had the new file's features stored under the old file's content hash;
    once the edit was undone, the next build took those features as the original file's."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_01", "07_02"]})
    clip, other = lib / "07" / "07_01.amc", lib / "07" / "07_02.amc"
    original = clip.read_bytes()
    real_sync = LibraryIndex._sync_catalogue

    def sync_then_edit(self, report, cancel=None):
        rows = real_sync(self, report, cancel)
        shutil.copyfile(other, clip)          # the user saves another motion over 07_01 now
        return rows

    monkeypatch.setattr(LibraryIndex, "_sync_catalogue", sync_then_edit)
    report = LibraryIndex(str(lib), cache=str(tmp_path / "cache")).update([tech], workers=workers, isolate=True)
    assert "07_01" not in report.computed
    assert any("07_01" in str(s) and "changed while" in str(s) for s in report.skipped), report.summary()
    monkeypatch.undo()
    clip.write_bytes(original)                # ... and undoes it: the file is the one hashed again
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    got = {e.clip: e for e in index.entries(tech, workers=1)}
    want = {e.clip: e for e in entries_from_paths(tech, [clip, other])}
    assert sorted(got) == ["07_01", "07_02"]
    for c in got:
        assert np.allclose(got[c].features["mean"], want[c].features["mean"]), c


@pytest.fixture
def mixed(cmu, tmp_path):
    """07_01.amc and 07_01.bvh in one folder (ids with the extension) and 07_02.amc."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_01", "07_02"]})
    shutil.copyfile(cmu / "bvh" / "07_01.bvh", lib / "07" / "07_01.bvh")
    return lib


def test_ids_of_an_amc_beside_a_bvh_of_its_stem_can_be_queried(mixed, tmp_path, monkeypatch, tech):
    """Such clips are indexed as 07/07_01.amc and 07/07_01.bvh; asking for either was
    '07/07_01.amc: no such file' (taken for a path from the working folder), 07_01 and 07/07_01
    were 'not in the library', and the build gave no note about the ids."""
    monkeypatch.chdir(tmp_path)   # not the library folder: the ids are not paths from here
    index = LibraryIndex(str(mixed), cache=str(tmp_path / "cache"))
    report = index.update([tech], workers=1)
    assert sorted(index.clips()) == ["07/07_01.amc", "07/07_01.bvh", "07_02"]
    assert any("07_01 is used by 2 files" in n and "07/07_01.amc, 07/07_01.bvh" in n for n in report.notes)
    amc = index.query("07/07_01.amc")
    bvh = index.query("07/07_01.bvh")
    assert (amc.clip, amc.start, amc.end) == ("07/07_01.amc", 1, 316)
    assert bvh.clip == "07/07_01.bvh" and bvh.end == 317   # the BVH has a T-pose first frame
    assert index.search("07/07_01.amc", tech, top=1, update=False)[0].clip == "07/07_01.amc"
    for bare in ("07_01", "07/07_01"):
        with pytest.raises(LibraryError, match="ambiguous.*07/07_01.amc, 07/07_01.bvh"):
            index.query(bare)
    with pytest.raises(LibraryError, match="no such file"):   # a path that is no clip id stays a path
        index.query("07/07_03.amc")


def test_a_path_that_exists_is_still_read_as_a_file(mixed, tmp_path, monkeypatch, tech, cmu):
    """A relative path that exists is the file at that path, as before, even where it looks like an id."""
    elsewhere = tmp_path / "work" / "07"
    elsewhere.mkdir(parents=True)
    shutil.copyfile(cmu / "asfamc" / "07" / "07.asf", elsewhere / "07.asf")
    shutil.copyfile(cmu / "asfamc" / "07" / "07_02.amc", elsewhere / "07_01.amc")
    monkeypatch.chdir(tmp_path / "work")
    q = LibraryIndex(str(mixed), cache=str(tmp_path / "cache")).query("07/07_01.amc")
    assert q.clip == "" and q.end == load_clip(elsewhere / "07_01.amc").frame_count   # 07_02's frames


@pytest.mark.parametrize("reader, header", [
    (read_labels, "clip\tclasses\tclasses"),
    (read_queries, "query\tclip\tstart_frame\tend_frame\tclass\tclip"),
])
def test_a_column_named_twice_is_refused(tmp_path, reader, header):
    """labels.tsv with two 'classes' columns was read with the last one's classes, without a word."""
    path = tmp_path / "t.tsv"
    rows = "07_01\twalk\trun\n" if reader is read_labels else "w\t35_01\t1\t10\twalk\t07_01\n"
    path.write_text(header + "\n" + rows)
    with pytest.raises(LabelsError, match="named twice") as e:
        reader(str(path))
    assert e.value.line == 1


def test_an_interrupt_while_starting_is_one_line(monkeypatch, capsys):
    """Ctrl-C while the command was still importing (before cli's own handling) printed a
    KeyboardInterrupt traceback."""
    from motion_index import __main__ as entry
    from motion_index import cli

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_parser", interrupted)
    try:
        code = entry.main(["index", "--library", "x", "--technique", "features"])
    except KeyboardInterrupt:
        pytest.fail("the KeyboardInterrupt reached the interpreter (a traceback)")
    assert code == 130
    err = capsys.readouterr().err
    assert err.strip() == "motion_index: error: interrupted"


def _demo(cmu, *args, **env):
    pytest.importorskip("bpy")
    return subprocess.run([sys.executable, "-m", "motion_index", "demo", *map(str, args)], capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, MOTION_INDEX_DATA=str(cmu), **env))


def test_demo_clip_without_a_skeleton_is_one_line(cmu, tmp_path):
    """A clip whose folder has no ASF gave an AcclaimError traceback."""
    (tmp_path / "data" / "asfamc" / "99").mkdir(parents=True)
    shutil.copyfile(cmu / "asfamc" / "35" / "35_01.amc", tmp_path / "data" / "asfamc" / "99" / "99_01.amc")
    r = _demo(cmu, "--data", tmp_path / "data", "--clips", "99_01", "--no-search", "--out", tmp_path / "d.blend")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "99_01.amc: no skeleton found" in lines[0] and not (tmp_path / "d.blend").exists()


def test_demo_search_that_fails_is_one_line(cmu, tmp_path):
    """A cache folder that cannot be made (a file given as the cache base) gave a RuntimeError
    traceback from the Build Index operator."""
    (tmp_path / "file").write_text("not a folder\n")
    r = _demo(cmu, "--clips", "35_01", "--out", tmp_path / "d.blend", MOTION_INDEX_CACHE=str(tmp_path / "file"))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("motion_index demo: Build failed: ") and "not a folder" in lines[0]
    assert not (tmp_path / "d.blend").exists() and (tmp_path / "file").read_text() == "not a folder\n"


def test_a_skeleton_that_fails_names_each_clip_it_leaves_out(cmu, tmp_path, tech):
    """An ASF that fails when the clips are read (cut short) gave one identical line per clip,
    naming the ASF only, in the build report and in every search's warnings: which clips were out
    of the index could not be told. The listing's own skeleton errors already named the clip."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_01", "07_02"], "09": ["09_06"]})
    with open(lib / "07" / "07.asf", "r+b") as f:
        f.truncate(1000)
    for attempt in range(2):   # read, then remembered as a failure of unchanged files
        report = LibraryIndex(str(lib), cache=str(tmp_path / "cache")).update([tech], workers=1)
        assert report.clips == 1, report.summary()
        lines = sorted(str(s) for s in report.skipped)
        assert len(lines) == 2 and all(str(lib / "07" / "07.asf") in line for line in lines), lines
        for line, clip in zip(lines, ("07_01", "07_02")):
            assert line.endswith(f"(the skeleton of {lib / '07' / clip}.amc)"), line


# every character a terminal may act on rather than show: C0 but newline, DEL, C1, bidi controls
TERMINAL_CONTROLS = ({chr(c) for c in range(0x20) if chr(c) != "\n"} | {chr(c) for c in range(0x7f, 0xa0)}
                     | set("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"))
ESC_NAME = "a\x1b[31mred\u202elmx"      # turns the terminal red, then shows the rest right to left
SHOWN = "a\\x1b[31mred\\u202elmx"         # what Python's repr shows for it (written out by hand)
BAD = "bad\x1b]0;title\x07"            # sets the window title
BAD_SHOWN = "bad\\x1b]0;title\\x07"
ACCENTED = "café_日本 x"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "motion_index", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def test_names_holding_terminal_controls_are_printed_escaped(linked_library, cmu, tmp_path):
    """File names with ESC sequences and a bidi override were printed raw by index, search and
    evaluate (paths, clip ids, skip lines, errors): a crafted name could rewrite the terminal.
    They show escaped, as Python's repr shows them; an accented name prints as it is; the files
    written (report.json) and --json keep the true names."""
    lib = linked_library(tmp_path / f"lib{ESC_NAME}", ["07_09"])
    (lib / "07" / f"{ESC_NAME}.amc").symlink_to(cmu / "asfamc" / "07" / "07_10.amc")
    (lib / "07" / f"{ACCENTED}.amc").symlink_to(cmu / "asfamc" / "07" / "07_11.amc")
    (lib / "07" / f"{BAD}.amc").write_text("junk\n")
    labels, queries = tmp_path / "labels.tsv", tmp_path / "queries.tsv"
    labels.write_text("clip\tsubject\tframes\tfps\tcmu_description\tclasses\n07_09\t07\t316\t120\twalk\twalk\n"
                      f"{ACCENTED}\t07\t316\t120\twalk\twalk\n", encoding="utf-8")
    queries.write_text("query\tclip\tstart_frame\tend_frame\tclass\nwalk\t07_09\t1\t120\twalk\n")
    out = tmp_path / f"out{BAD}"
    common = ("--library", lib, "--technique", "features", "--cache", tmp_path / "cache", "--workers", "1")
    runs = [_cli("index", *common), _cli("search", *common, "--query", "07_09", "--top", "0"),
            _cli("search", *common, "--query", lib / "07" / f"{BAD}.amc"),
            _cli("evaluate", *common, "--labels", labels, "--queries", queries, "--out", out),
            _cli("index", *common, ESC_NAME)]   # argparse repeats an unknown argument as given
    assert [r.returncode for r in runs] == [0, 0, 2, 0, 2], [r.stderr for r in runs]
    for r in runs:
        for text in (r.stdout, r.stderr):
            assert not TERMINAL_CONTROLS & set(text), text
    shown_lib = str(lib).replace(ESC_NAME, SHOWN)
    index, search, error, evaluate, usage = runs
    assert f"library {shown_lib}\n" in index.stdout
    assert f"skipped {shown_lib}/07/{BAD_SHOWN}.amc:1: " in index.stdout
    assert f" {shown_lib}/07/{SHOWN}.amc\n" in search.stdout and f" {SHOWN} " in search.stdout
    assert f" {shown_lib}/07/{ACCENTED}.amc\n" in search.stdout
    assert f"motion_index: warning: skipped {shown_lib}/07/{BAD_SHOWN}.amc:1: " in search.stderr
    assert error.stderr.startswith(f"motion_index: error: {shown_lib}/07/{BAD_SHOWN}.amc:1: ")
    assert f"wrote {tmp_path}/out{BAD_SHOWN}/report.json\n" in evaluate.stdout
    assert usage.stderr.endswith(f"motion_index: error: unrecognized arguments: {SHOWN}\n")
    assert json.loads((out / "report.json").read_text(encoding="utf-8"))["library"] == str(lib)
    found = _cli("search", *common, "--query", "07_09", "--top", "0", "--json")
    assert {m["path"] for m in json.loads(found.stdout)["matches"]} >= {str(lib / "07" / f"{ESC_NAME}.amc")}


def test_printable_escapes_terminal_controls_only():
    """Controls (C0 with tab and newline, DEL, C1), bidi controls and the bytes of a name that is not
    UTF-8 shown as repr shows them; letters, spaces and backslashes of ordinary names unchanged."""
    assert printable("café 日本 a\\b 'q'") == "café 日本 a\\b 'q'"
    assert printable("\x00\t\n\x1b\x7f\x85\x9b\u202e\u2066\u200f") == (
        r"\x00\t\n\x1b\x7f\x85\x9b\u202e\u2066\u200f")
    assert printable(os.fsdecode(b"S\xff.amc")) == r"S\xff.amc"
