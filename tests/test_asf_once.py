"""A library build parses each ASF skeleton once, not once per clip (``asf.read_asf_memo``); an ASF
edited between builds is read again, and a broken one fails every clip that needs it."""

import os
import shutil
import sys

import numpy as np
import pytest

from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.library.index import LibraryIndex
from motion_index.io_amc import asf as asf_module
from motion_index.io_amc.errors import AcclaimError

import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)
from motion_index_test_library import assert_same_entries  # noqa: E402  (tests/library_copies.py)

CLIPS = ["35_01", "35_02", "35_03", "35_04", "35_05", "35_06"]


def cut_amc(text, frames):
    """The header and first ``frames`` frames of an AMC text."""
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.strip().isdigit()]
    return "".join(lines[:starts[frames]] if len(starts) > frames else lines)


@pytest.fixture
def lib35(cmu, tmp_path):
    """One ASF (35.asf) and six AMCs of subject 35, cut to 120 frames, in a folder of their own."""
    folder = tmp_path / "lib" / "35"
    folder.mkdir(parents=True)
    shutil.copyfile(cmu / "asfamc" / "35" / "35.asf", folder / "35.asf")
    for clip in CLIPS:
        text = (cmu / "asfamc" / "35" / f"{clip}.amc").read_text()
        (folder / f"{clip}.amc").write_text(cut_amc(text, 120))
    return folder


@pytest.fixture
def parses(monkeypatch, tmp_path):
    """Counts calls to the ASF parser, in this process and in forked workers (one line per call in a
    file), with nothing remembered from earlier tests. ``parses()`` is the count so far."""
    log = tmp_path / "parses.log"
    real = asf_module.parse_asf

    def counted(data, path="<text>"):
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {path}\n")
        return real(data, path)

    monkeypatch.setattr(asf_module, "parse_asf", counted)
    monkeypatch.setattr(asf_module, "_memo", {}, raising=False)  # raising=False: fails on the old code's counts
    return lambda: len(log.read_text().splitlines()) if log.exists() else 0


def test_each_asf_is_parsed_once_per_build(lib35, tmp_path, parses):
    tech = toy.ToyMean()
    index = LibraryIndex(lib35.parent, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == CLIPS and not report.skipped
    assert parses() == 1  # was 1 + 6: once for the skeleton warnings, then once per clip
    got = {e.clip: e for e in index.entries(tech, update=False)}
    assert_same_entries(got, entries_from_paths(tech, sorted(lib35.glob("*.amc"))))  # read without the memo


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts parses in forked workers")
def test_workers_do_not_parse_the_asf_per_clip(lib35, tmp_path, parses, monkeypatch):
    tech = toy.ToyMean()
    serial = LibraryIndex(lib35.parent, cache=tmp_path / "serial")
    serial.update([tech], workers=1)
    before = parses()
    monkeypatch.setattr(asf_module, "_memo", {}, raising=False)  # nothing remembered from the serial build
    index = LibraryIndex(lib35.parent, cache=tmp_path / "cache")
    report = index.update([tech], workers=2)
    assert sorted(report.computed) == CLIPS and not report.skipped
    assert parses() - before <= 1 + 2  # at most once in the build's process and once per worker (was 7)
    got = {e.clip: e for e in index.entries(tech, update=False)}
    assert_same_entries(got, serial.entries(tech, update=False))


def test_an_asf_edited_between_builds_is_read_again(lib35, tmp_path, parses):
    tech = toy.ToyMean()
    index = LibraryIndex(lib35.parent, cache=tmp_path / "cache")
    index.update([tech], workers=1)
    before = {e.clip: e.features["mean"] for e in index.entries(tech, update=False)}
    asf = lib35 / "35.asf"
    data = asf.read_bytes()  # as bytes: the CMU files have CRLF line ends
    at = data.index(b"length ", data.index(b"lfemur")) + len(b"length ")
    digit = data[at:at + 1]
    assert digit.isdigit() and digit != b"9"
    st = asf.stat()
    asf.write_bytes(data[:at] + b"9" + data[at + 1:])  # a longer thigh, the same file size
    os.utime(asf, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the stat changes, however fast the edit
    assert asf.stat().st_size == st.st_size
    count = parses()
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == CLIPS and not report.skipped
    assert parses() == count + 1
    got = {e.clip: e for e in index.entries(tech, update=False)}
    assert_same_entries(got, entries_from_paths(tech, sorted(lib35.glob("*.amc"))))
    assert all(not np.allclose(got[c].features["mean"], before[c]) for c in CLIPS)


def test_a_broken_asf_fails_each_clip_and_is_not_remembered(lib35, tmp_path, parses):
    asf = lib35 / "35.asf"
    text = asf.read_text()
    line = text[:text.index("angle deg")].count("\n") + 1
    asf.write_text(text.replace("angle deg", "angle grad", 1))
    for _ in range(2):  # the same error each time, file, line and reason
        with pytest.raises(AcclaimError) as e:
            asf_module.read_asf_memo(asf)
        assert (e.value.path, e.value.line) == (str(asf), line) and "angle unit" in e.value.reason
    assert asf_module._memo == {}
    tech = toy.ToyMean()
    index = LibraryIndex(lib35.parent, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert len(report.skipped) == len(CLIPS) and not report.computed
    for skip in report.skipped:
        assert (skip.path, skip.line) == (str(asf), line) and "angle unit" in skip.reason
    st = asf.stat()
    asf.write_text(text)  # mended
    os.utime(asf, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == CLIPS and not report.skipped


def test_memo_keys_on_the_path_given_and_the_file_stat(lib35, tmp_path, parses):
    asf = lib35 / "35.asf"
    first = asf_module.read_asf_memo(asf)
    assert asf_module.read_asf_memo(asf) is first and asf_module.read_asf_memo(str(asf)) is first
    link = tmp_path / "link.asf"
    link.symlink_to(asf)
    linked = asf_module.read_asf_memo(link)  # the same file by another name: named as asked
    assert linked is not first and linked.path == str(link) and linked.bone_names == first.bone_names
    assert parses() == 2
    st = asf.stat()
    os.utime(asf, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert asf_module.read_asf_memo(asf) is not first and parses() == 3
