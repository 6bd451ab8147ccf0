"""The library index: scanning, incremental updates, broken clips, cancel, parallel builds, search."""

import os
import pathlib
import shutil
import sys
import threading
import time

import numpy as np
import pytest

from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.library.labels import read_labels
from motion_index.indexers.library.index import LibraryError, LibraryIndex, default_cache_dir, scan
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc.clip import load_clip


import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)

from motion_index_test_library import SMALL, assert_same_entries, make_library  # noqa: E402  (tests/library_copies.py)


@pytest.fixture
def lib(cmu, tmp_path):
    return make_library(cmu, tmp_path / "lib")


def stored(index, tech):
    return {e.clip: e for e in index.entries(tech, update=False)}


def test_scan_real_library(cmu):
    clips, skipped = scan(cmu / "asfamc")
    assert len(clips) == 95 and not skipped
    ids = [c.clip for c in clips]
    assert len(set(ids)) == 95 and "35_01" in ids
    for c in clips:  # every clip uses its own subject's skeleton
        assert os.path.basename(c.asf) == c.clip.split("_")[0] + ".asf"


def test_first_build_matches_direct_computation(lib, tmp_path):
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == sorted(sum(SMALL.values(), []))
    assert report.reused == 0 and not report.skipped and report.clips == 5
    got = stored(index, tech)
    assert_same_entries(got, entries_from_paths(tech, sorted(lib.rglob("*.amc"))))  # no cache at all


def test_incremental_updates(lib, tmp_path):
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    index.update([tech], workers=1)

    again = LibraryIndex(lib, cache=tmp_path / "cache")  # a new process would start like this
    t0 = time.perf_counter()
    report = again.update([tech], workers=1)
    assert time.perf_counter() - t0 < 1.0
    assert report.computed == [] and report.reused == 5 and report.removed == []

    # touching a file (new mtime, same bytes) rehashes it but recomputes nothing
    amc = lib / "07" / "07_10.amc"
    st = amc.stat()
    os.utime(amc, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    assert again.update([tech], workers=1).computed == []

    # changing the bytes (a trailing comment) recomputes that clip only
    before = stored(again, tech)
    amc.write_bytes(b"# edited\n" + amc.read_bytes())
    report = again.update([tech], workers=1)
    assert report.computed == ["07_10"] and report.reused == 4
    after = stored(again, tech)
    assert np.array_equal(after["07_10"].features["mean"], before["07_10"].features["mean"])

    # changing a skeleton recomputes every clip of that subject
    with open(lib / "07" / "07.asf", "a") as f:
        f.write("\n")
    assert sorted(again.update([tech], workers=1).computed) == ["07_09", "07_10", "07_11"]

    # removing a clip drops it and its array file
    files_before = set((tmp_path / "cache" / "arrays").rglob("*.npz"))
    (lib / "09" / "09_06.amc").unlink()
    report = again.update([tech], workers=1)
    assert report.removed == ["09_06"] and report.computed == []
    assert "09_06" not in stored(again, tech)
    files_after = set((tmp_path / "cache" / "arrays").rglob("*.npz"))
    assert len(files_before - files_after) == 1 and not files_after - files_before


def test_parameters_are_part_of_the_key(lib, tmp_path):
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    a, b = toy.ToyMean(), toy.ToyMean(scale=2.0)
    index.update([a], workers=1)
    report = index.update([a, b], workers=1)
    assert report.reused == 5 and len(report.computed) == 5
    ea, eb = stored(index, a), stored(index, b)
    for clip in ea:
        assert np.allclose(eb[clip].features["mean"], 2.0 * ea[clip].features["mean"])


def test_broken_clip_is_reported_and_skipped(cmu, lib, tmp_path):
    shutil.copyfile(cmu / "broken" / "07_12_truncated.amc", lib / "07" / "07_12_truncated.amc")
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=2)
    assert len(report.computed) == 5
    (skip,) = report.skipped
    assert skip.path.endswith("07_12_truncated.amc")
    assert skip.line == len((lib / "07" / "07_12_truncated.amc").read_bytes().splitlines())
    assert "truncated" in skip.reason and "244" in skip.reason
    assert "07_12_truncated" not in stored(index, tech)
    # unchanged broken file: reported again, not re-read
    report = index.update([tech], workers=1)
    assert report.computed == [] and [s.reason for s in report.skipped] == [skip.reason]
    assert "07_12_truncated.amc:" in report.summary() and report.clips == 5
    # once repaired (here: replaced by a good take) it is indexed and no longer reported
    shutil.copyfile(cmu / "asfamc" / "07" / "07_01.amc", lib / "07" / "07_12_truncated.amc")
    report = index.update([tech], workers=1)
    assert report.computed == ["07_12_truncated"] and report.skipped == [] and report.clips == 6
    assert index.update([tech], workers=1).skipped == []


def test_missing_skeleton_is_reported(cmu, lib, tmp_path):
    (lib / "orphan").mkdir()
    shutil.copyfile(cmu / "asfamc" / "35" / "35_01.amc", lib / "orphan" / "35_01.amc")
    report = LibraryIndex(lib, cache=tmp_path / "cache").update([toy.ToyMean()], workers=1)
    assert len(report.computed) == 5
    assert len(report.skipped) == 1 and "no skeleton" in report.skipped[0].reason


def test_technique_failure_on_one_clip_skips_it(lib, tmp_path):
    tech = toy.FailsOn(fail="07_11")
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=2)
    assert sorted(report.computed) == ["02_02", "07_09", "07_10", "09_06"]
    (skip,) = report.skipped
    assert skip.path.endswith("07_11.amc") and "cannot handle 07_11" in skip.reason


def test_indexed_clips_from_the_catalogue_match_the_entries(lib, tmp_path, monkeypatch):
    """indexed_clips names the clips entries(update=False) returns: not a clip the technique
    failed on, nor one whose stored features are another technique's or for older content, and
    it reads no array file."""
    fails, other = toy.FailsOn(fail="07_11"), toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    index.update([fails, other], workers=1)
    amc = lib / "09" / "09_06.amc"
    amc.write_bytes(b"# edited\n" + amc.read_bytes())
    index.update([other], workers=1)   # 09_06's catalogue row is new; fails' features are old
    want = {t.name: set(stored(index, t)) for t in (fails, other)}
    assert want[fails.name] == {"02_02", "07_09", "07_10"} and len(want[other.name]) == 5

    def no_reads(*a, **k):
        raise AssertionError("indexed_clips read an array file")
    monkeypatch.setattr(index.store, "load_features", no_reads)
    assert {t.name: index.indexed_clips(t) for t in (fails, other)} == want


def test_crashed_worker_leaves_old_index_usable(lib, tmp_path):
    good = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    index.update([good], workers=1)
    before = stored(index, good)
    edited = lib / "07" / "07_09.amc"  # one clip changes, then the build dies
    edited.write_bytes(b"# edited\n" + edited.read_bytes())
    with pytest.raises(LibraryError, match="worker process died"):
        index.update([good, toy.CrashesOn(crash="07_09,07_10,07_11,09_06,02_02")], workers=2)
    fresh = LibraryIndex(lib, cache=tmp_path / "cache")
    after = stored(fresh, good)
    assert set(after) <= set(before) and len(after) >= 4  # the changed clip may be pending
    for clip, e in after.items():
        assert np.array_equal(e.features["mean"], before[clip].features["mean"])
    report = fresh.update([good], workers=1)
    assert set(report.computed) <= {"07_09"} and len(stored(fresh, good)) == 5


@pytest.mark.parametrize("workers", [1, 2])
def test_cancel_keeps_a_consistent_index(lib, tmp_path, workers):
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    stop = threading.Event()
    seen = []

    def progress(done, total, clip):
        seen.append((done, total, clip))
        stop.set()

    report = index.update([tech], workers=workers, progress=progress, cancel=stop)
    assert report.cancelled and 1 <= len(report.computed) < 5
    assert seen[0][:2] == (1, 5)
    got = stored(LibraryIndex(lib, cache=tmp_path / "cache"), tech)
    assert sorted(got) == sorted(report.computed)
    direct = {e.clip: e for e in entries_from_paths(tech, sorted(lib.rglob("*.amc")))}
    for clip, e in got.items():
        assert np.array_equal(e.features["mean"], direct[clip].features["mean"])
    rest = index.update([tech], workers=1)
    assert sorted(rest.computed + report.computed) == sorted(direct) and rest.reused == len(report.computed)
    leftovers = [p for p in (tmp_path / "cache").rglob("*") if p.name.startswith(".tmp-")]
    assert leftovers == []


def test_cancel_as_callable(lib, tmp_path):
    report = LibraryIndex(lib, cache=tmp_path / "cache").update([toy.ToyMean()], workers=1, cancel=lambda: True)
    assert report.cancelled and report.computed == []


def test_parallel_and_serial_builds_are_identical(lib, tmp_path):
    tech = toy.ToyMean()
    serial = LibraryIndex(lib, cache=tmp_path / "serial")
    parallel = LibraryIndex(lib, cache=tmp_path / "parallel")
    serial.update([tech], workers=1)
    parallel.update([tech], workers=2)
    a, b = stored(serial, tech), stored(parallel, tech)
    assert sorted(a) == sorted(b) and len(a) == 5
    for clip in a:
        assert np.array_equal(a[clip].frame_map, b[clip].frame_map) and a[clip].frames == b[clip].frames
        for k in a[clip].features:
            assert np.array_equal(a[clip].features[k], b[clip].features[k])


def test_queries_and_search(cmu, lib, tmp_path):
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache", labels=cmu / "labels.tsv")
    q = index.query("07_10:11-90")
    assert (q.clip, q.start, q.end) == ("07_10", 11, 90)
    assert q.data.frame_map[0] >= 11 and q.data.frame_map[-1] <= 90
    whole = index.query("07_10")
    assert (whole.start, whole.end) == (1, 301)
    by_path = index.query(str(lib / "07" / "07_10.amc"))
    assert by_path.clip == "07_10" and np.allclose(by_path.data.positions, whole.data.positions)
    clip = load_clip(str(lib / "07" / "07_10.amc"))
    raw = index.query(motion_data(clip, 30.0, 11, 90))
    assert np.allclose(raw.data.positions, q.data.positions)

    matches = index.search("07_10", tech, top=None)
    assert len(matches) == 5 and matches[0].clip == "07_10" and matches[0].score == pytest.approx(0, abs=1e-12)
    assert all(m.path.endswith(m.clip + ".amc") for m in matches)
    assert [m.score for m in matches] == sorted(m.score for m in matches)
    assert len(index.search("07_10", tech, top=2)) == 2
    # labels reach the entries
    labels = read_labels(cmu / "labels.tsv")
    for e in index.entries(tech, update=False):
        assert e.classes == labels[e.clip].classes and e.description == labels[e.clip].description

    with pytest.raises(LibraryError, match="99_99 is not in the library"):
        index.query("99_99")
    with pytest.raises(LibraryError, match="outside clip 07_10"):
        index.query("07_10:250-400")
    with pytest.raises(LibraryError, match="outside clip"):
        index.query("07_10:0-10")


def test_library_errors(tmp_path):
    with pytest.raises(LibraryError, match="not found"):
        LibraryIndex(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LibraryError, match="no .amc or .bvh files"):
        LibraryIndex(tmp_path / "empty", cache=tmp_path / "c").update([toy.ToyMean()])


def test_default_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MOTION_INDEX_CACHE", str(tmp_path))
    a, b = default_cache_dir("/data/lib_a"), default_cache_dir("/data/lib_b")
    assert os.path.dirname(a) == str(tmp_path) and a != b
    assert default_cache_dir("/data/lib_a/") == a


def test_spawned_workers_import_the_package_by_its_own_name(lib, tmp_path, monkeypatch):
    """The spawn path (macOS, Windows): fresh interpreters bootstrap the package without its
    __init__ (which needs bpy inside Blender) and give the same arrays as a serial build."""
    import multiprocessing
    from motion_index.indexers import TECHNIQUES, load_all
    from motion_index.indexers.library import index as library
    load_all()
    name = next((n for n in ("dtw_3d", "features", "dtw_quat") if n in TECHNIQUES), None)
    if name is None:
        pytest.skip("no technique module present yet")
    tech = TECHNIQUES[name]()
    serial = LibraryIndex(lib, cache=tmp_path / "serial")
    serial.update([tech], workers=1)
    monkeypatch.setattr(library, "_pool_context", lambda: multiprocessing.get_context("spawn"))
    spawned = LibraryIndex(lib, cache=tmp_path / "spawned")
    report = spawned.update([tech], workers=2)
    assert len(report.computed) == 5 and not report.skipped
    a, b = stored(serial, tech), stored(spawned, tech)
    for clip in a:
        for k in a[clip].features:
            assert np.array_equal(a[clip].features[k], b[clip].features[k])


BL_EXT_SCRIPT = '''
import importlib, multiprocessing, sys, types
def run(ext_dir, lib, cache):
    # the package as Blender loads an extension: bl_ext.user_default.motion_index, no motion_index
    for name, path in (("bl_ext", []), ("bl_ext.user_default", [ext_dir])):
        m = types.ModuleType(name); m.__path__ = path; sys.modules[name] = m
    library = importlib.import_module("bl_ext.user_default.motion_index.indexers.library.index")
    from bl_ext.user_default.motion_index.indexers import technique, TECHNIQUES, load_all
    load_all()
    assert "motion_index" not in sys.modules
    library._pool_context = lambda: multiprocessing.get_context("spawn")
    name = next(n for n in ("dtw_3d", "features", "dtw_quat") if n in TECHNIQUES)
    report = library.LibraryIndex(lib, cache=cache).update([technique(name)], workers=2)
    print(len(report.computed), len(report.skipped))
if __name__ == "__main__":
    run(*sys.argv[1:])
'''


def test_spawned_workers_under_a_blender_package_name(lib, tmp_path):
    import subprocess
    from motion_index.indexers import TECHNIQUES, load_all
    load_all()
    if not any(n in TECHNIQUES for n in ("dtw_3d", "features", "dtw_quat")):
        pytest.skip("no technique module present yet")
    ext = tmp_path / "extensions"
    ext.mkdir()
    (ext / "motion_index").symlink_to(pathlib.Path(__file__).resolve().parents[1], target_is_directory=True)
    script = tmp_path / "bl_ext_spawn.py"
    script.write_text(BL_EXT_SCRIPT)
    r = subprocess.run([sys.executable, str(script), str(ext), str(lib), str(tmp_path / "cache")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["5", "0"]


def test_labels_found_beside_the_library(cmu, lib, tmp_path):
    from motion_index.indexers.library.labels import LabelsError
    (lib / "labels.tsv").write_text((cmu / "labels.tsv").read_text())
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    assert index.labels["07_10"].classes == ("walk",)
    (lib / "labels.tsv").write_text("not\ta labels file\n")
    index = LibraryIndex(lib, cache=tmp_path / "cache")  # optional file: a warning, not an error
    assert index.labels == {} and "classes" in index.labels_warning
    with pytest.raises(LabelsError, match="missing column"):
        LibraryIndex(lib, cache=tmp_path / "cache", labels=lib / "labels.tsv")
