"""Two builds (or a build and a search) on one cache folder at the same moment: defects found by a
probe of concurrency and cache integrity. The races are made deterministic by hooks at the point
where one build is half-way through a write when the other runs: no timing, no sleeps."""

import json
import os
import sqlite3
import threading

import pytest

from motion_index.indexers.library import cache as cache_mod
from motion_index.indexers.library.cache import MARKER, FeatureStore
from motion_index.indexers.library.index import LibraryIndex

import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)
from motion_index_test_library import make_library  # noqa: E402  (tests/library_copies.py)


class Scaled(toy.ToyMean):
    """Another technique (its own key and arrays folder) for a second build on the same cache."""

    name = "toy_scaled"

    def features(self, data):
        f = super().features(data)
        return {"mean": f["mean"] * 2.0, "height": f["height"]}


def test_two_builds_starting_on_a_new_cache_folder_both_open_it(tmp_path, monkeypatch):
    """A build that lists a new cache folder while another is writing its marker saw the other's
    temporary marker file and refused the folder as not made by Motion Index."""
    root, lib = tmp_path / "cache", str(tmp_path)
    other = []

    def hooked(real):   # a new folder's marker is made by atomic_create (once, exclusively)
        def write_marker(path, write, **kw):
            def then_open_another(f):
                write(f)
                if path.endswith(MARKER) and not other:   # the temporary marker is in the folder now
                    other.append(None)
                    other[0] = FeatureStore(root, library=lib)
            return real(path, then_open_another, **kw)
        return write_marker

    monkeypatch.setattr(cache_mod, "atomic_write", hooked(cache_mod.atomic_write))
    if hasattr(cache_mod, "atomic_create"):
        monkeypatch.setattr(cache_mod, "atomic_create", hooked(cache_mod.atomic_create))
    first = FeatureStore(root, library=lib)
    assert other[0].reset_reason is None and first.reset_reason is None
    other[0].put_clips([cache_mod.ClipRow("07_01", "/x/07_01.amc", "/x/07.asf", 1, 2, 3, 4, "c" * 64)])
    assert list(first.clips()) == ["07_01"]


def test_two_libraries_starting_on_one_new_cache_folder_do_not_both_take_it(tmp_path, monkeypatch):
    """Builds of two libraries given the same new --cache at once: each listed the empty folder,
    then wrote its marker over the other's, and both built into one catalogue (9 of 40 trials of
    two processes, found by a headless probe). The marker is now made only where there is none."""
    from motion_index.indexers.library.cache import CacheError
    root = tmp_path / "cache"
    lib_a, lib_b = os.path.realpath(tmp_path / "a"), os.path.realpath(tmp_path / "b")
    real, done = json.dumps, []

    def dumps(obj, *args, **kwargs):   # B has listed the empty folder and is about to write its marker
        if isinstance(obj, dict) and obj.get("library") == lib_b and not done:
            done.append(FeatureStore(root, library=lib_a))   # A makes the folder its own meanwhile
        return real(obj, *args, **kwargs)

    monkeypatch.setattr(cache_mod.json, "dumps", dumps)
    with pytest.raises(CacheError, match="holds the index of the library"):
        FeatureStore(root, library=lib_b)
    assert done and json.loads((root / MARKER).read_text())["library"] == lib_a
    assert sorted(p.name for p in root.iterdir()) == sorted([MARKER, cache_mod.CATALOGUE])


def test_two_builds_creating_the_catalogue_at_once_keep_it(tmp_path, monkeypatch):
    """Two processes creating a new catalogue: the second to write the format row failed on the
    first one's row, took the catalogue for damaged and deleted it, under the first process, whose
    next write then failed as `not writable`."""
    root, lib = tmp_path / "cache", str(tmp_path)
    FeatureStore(root, library=lib).close()
    (root / cache_mod.CATALOGUE).unlink()          # marker kept: the next opening makes the catalogue
    real, other = sqlite3.connect, []

    def connect(*args, **kw):
        conn = real(*args, **kw)
        if not other:
            def trace(statement):
                # the first process has made the tables and is about to write its format row:
                # the second one opens the catalogue now (its own connection, not traced)
                if "INTO meta" in statement and not other:
                    other.append(None)
                    other[0] = FeatureStore(root, library=lib)
            conn.set_trace_callback(trace)
        return conn

    monkeypatch.setattr(cache_mod.sqlite3, "connect", connect)
    first = FeatureStore(root, library=lib)
    monkeypatch.undo()
    assert other, "the hook did not run"
    assert first.reset_reason is None and other[0].reset_reason is None
    first.put_clips([cache_mod.ClipRow("07_01", "/x/07_01.amc", "/x/07.asf", 1, 2, 3, 4, "c" * 64)])
    assert list(other[0].clips()) == ["07_01"]


def test_a_builds_garbage_collection_keeps_what_another_build_is_writing(cmu, tmp_path, monkeypatch):
    """Build A (one technique) cleans up the cache when it ends while build B (another technique)
    has written a clip's arrays and not yet recorded them: A deleted B's file, so B's catalogue
    named a missing file and B's next build computed the clip again."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_09", "07_10"], "09": ["09_06"]})
    cache = tmp_path / "cache"
    a, b = toy.ToyMean(), Scaled()
    b_written, a_done = threading.Event(), threading.Event()
    real_savez, real_gc = cache_mod._atomic_savez, FeatureStore.collect_garbage
    b_thread, b_report = [], []

    def savez(path, arrays):
        n = real_savez(path, arrays)
        if b_thread and threading.current_thread() is b_thread[0] and not b_written.is_set():
            b_written.set()                      # B's first file is in place, its row not yet written
            assert a_done.wait(60)
        return n

    def run_b():
        b_report.append(LibraryIndex(lib, cache=cache).update([b], workers=1))

    def gc(store, *args, **kw):
        if threading.current_thread() is threading.main_thread() and not b_thread:
            b_thread.append(threading.Thread(target=run_b))
            b_thread[0].start()                  # B runs while A is about to clean up
            assert b_written.wait(60)
        return real_gc(store, *args, **kw)

    monkeypatch.setattr(cache_mod, "_atomic_savez", savez)
    monkeypatch.setattr(FeatureStore, "collect_garbage", gc)
    try:
        report = LibraryIndex(lib, cache=cache).update([a], workers=1)
        assert len(report.computed) == 3, report.summary()
    finally:
        a_done.set()
        if b_thread:
            b_thread[0].join(60)
    monkeypatch.undo()
    assert b_report and len(b_report[0].computed) == 3
    again = LibraryIndex(lib, cache=cache)
    for tech in (a, b):
        report = again.update([tech], workers=1)
        assert report.computed == [] and report.reused == 3, (tech.name, report.summary())
        assert len(again.entries(tech, update=False)) == 3


def test_garbage_older_than_the_build_still_goes(cmu, tmp_path):
    """The clean-up still deletes files of the store's naming that no row names, written before
    the build began (an earlier version's, a killed build's)."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_09"]})
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    tech = toy.ToyMean()
    index.update([tech], workers=1)
    key_dir = next(d for d in (tmp_path / "cache" / "arrays").iterdir() if d.is_dir())
    stray = key_dir / "07_10.0123456789abcdef.npz"
    stray.write_bytes(b"x")
    index.update([tech], workers=1)
    assert not stray.exists()


def test_a_search_meeting_a_file_another_build_replaced_keeps_that_builds_row(cmu, tmp_path, monkeypatch):
    """A search reads the catalogue, then another build stores an edited clip's new features and
    deletes the old file before the search loads it: the search took the file for corrupt and
    deleted the other build's new row too, so it computed the clip again itself."""
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_09", "07_10"]})
    cache = tmp_path / "cache"
    tech = toy.ToyMean()
    LibraryIndex(lib, cache=cache).update([tech], workers=1)
    searching = LibraryIndex(lib, cache=cache)
    real_load, done = FeatureStore.load_features, []

    def load(store, row):
        if row.clip == "07_09" and not done:
            done.append(True)                    # the user edits 07_09; another build stores it
            (lib / "07" / "07_09.amc").write_bytes((cmu / "asfamc" / "07" / "07_11.amc").read_bytes())
            other = LibraryIndex(lib, cache=cache)
            assert other.update([tech], workers=1).computed == ["07_09"]
            other.close()
        return real_load(store, row)

    monkeypatch.setattr(FeatureStore, "load_features", load)
    computed = []
    real_write = FeatureStore.write_features

    def write(store, clip, *args, **kw):
        computed.append(clip)
        return real_write(store, clip, *args, **kw)

    monkeypatch.setattr(FeatureStore, "write_features", write)
    got = {e.clip: e for e in searching.entries(tech, update=False)}
    assert done and sorted(got) == ["07_09", "07_10"]
    assert computed == ["07_09"]                 # the other build's write only; the search reused it
    fresh = {e.clip: e for e in LibraryIndex(lib, cache=tmp_path / "fresh").entries(tech)}
    for clip in got:
        assert (got[clip].features["mean"] == fresh[clip].features["mean"]).all()
