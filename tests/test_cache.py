"""The on-disk store: corrupt, truncated, foreign and pickled cache files are detected and rebuilt."""

import os
import pathlib
import shutil
import sqlite3

import numpy as np
import pytest

from motion_index.indexers.library.cache import (CATALOGUE, FORMAT_VERSION, CorruptEntry, FeatureStore, canonical_json,
                                         read_npz, technique_key)
from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.library.index import LibraryIndex


import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)
CLIPS = ("07_09", "07_10", "07_11")


@pytest.fixture
def built(cmu, tmp_path):
    """(index, technique, direct entries) for a three-clip library copied into tmp_path."""
    lib = tmp_path / "lib" / "07"
    lib.mkdir(parents=True)
    shutil.copyfile(cmu / "asfamc" / "07" / "07.asf", lib / "07.asf")
    for c in CLIPS:
        shutil.copyfile(cmu / "asfamc" / "07" / f"{c}.amc", lib / f"{c}.amc")
    tech = toy.ToyMean()
    index = LibraryIndex(tmp_path / "lib", cache=tmp_path / "cache")
    assert len(index.update([tech], workers=1).computed) == 3
    direct = {e.clip: e for e in entries_from_paths(tech, sorted(lib.glob("*.amc")))}
    return index, tech, direct


def npz_of(index, clip):
    (path,) = (pathlib.Path(index.cache_dir) / "arrays").rglob(f"{clip}.*.npz")
    return path


def assert_complete(index, tech, direct):
    got = {e.clip: e for e in LibraryIndex(index.library, cache=index.cache_dir).entries(tech, update=False)}
    assert sorted(got) == sorted(direct)
    for clip, e in direct.items():
        for k in e.features:
            assert np.array_equal(got[clip].features[k], e.features[k])


def test_truncated_npz_is_rebuilt_on_update(built):
    index, tech, direct = built
    path = npz_of(index, "07_10")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert report.computed == ["07_10"] and report.reused == 2
    assert_complete(index, tech, direct)


def test_garbage_npz_of_the_right_size_is_rebuilt_on_load(built):
    index, tech, direct = built
    path = npz_of(index, "07_11")
    path.write_bytes(os.urandom(path.stat().st_size))
    fresh = LibraryIndex(index.library, cache=index.cache_dir)
    entries = {e.clip: e for e in fresh.entries(tech)}  # loads, finds it corrupt, recomputes
    assert sorted(entries) == sorted(CLIPS)
    assert np.array_equal(entries["07_11"].features["mean"], direct["07_11"].features["mean"])
    assert_complete(index, tech, direct)


class Boom:
    """Unpickling this would create the marker file: proof that code in a cache ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickled_object_array_is_rejected_not_executed(built, tmp_path):
    index, tech, direct = built
    path = npz_of(index, "07_09")
    marker = tmp_path / "executed"
    evil = np.empty(1, dtype=object)
    evil[0] = Boom(str(marker))
    with open(path, "wb") as f:  # same keys as a real entry, but an object array
        np.savez(f, frame_map=np.arange(3), f__mean=evil)
    with pytest.raises(CorruptEntry, match="object|pickle"):
        read_npz(path)
    con = sqlite3.connect(os.path.join(index.cache_dir, CATALOGUE))  # make the cheap size check pass
    with con:
        con.execute("UPDATE features SET nbytes=? WHERE clip='07_09'", (path.stat().st_size,))
    con.close()
    entries = {e.clip: e for e in LibraryIndex(index.library, cache=index.cache_dir).entries(tech)}
    assert not marker.exists()
    assert entries["07_09"].features["mean"].dtype == np.float64
    assert_complete(index, tech, direct)


def test_garbage_catalogue_is_rebuilt(built):
    index, tech, direct = built
    index.close()
    db = os.path.join(index.cache_dir, CATALOGUE)
    with open(db, "wb") as f:
        f.write(b"this is not a database" * 100)
    fresh = LibraryIndex(index.library, cache=index.cache_dir)
    report = fresh.update([tech], workers=1)
    assert report.reset_reason and "unreadable" in report.reset_reason
    assert sorted(report.computed) == sorted(CLIPS)
    assert_complete(index, tech, direct)


def test_damaged_catalogue_page_is_rebuilt(built):
    index, tech, direct = built
    index.close()
    db = os.path.join(index.cache_dir, CATALOGUE)
    data = bytearray(open(db, "rb").read())
    data[100:len(data)] = os.urandom(len(data) - 100)  # keep the header, wreck every page
    open(db, "wb").write(bytes(data))
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert report.reset_reason and sorted(report.computed) == sorted(CLIPS)
    assert_complete(index, tech, direct)


def test_other_format_version_is_rebuilt(built):
    index, tech, direct = built
    index.close()
    con = sqlite3.connect(os.path.join(index.cache_dir, CATALOGUE))
    with con:
        con.execute("UPDATE meta SET value=? WHERE key='format'", (str(FORMAT_VERSION + 1),))
    con.close()
    real = npz_of(index, "07_09")
    stale = real.with_name("07_09.0123456789abcdef.npz")  # of the store's naming
    foreign = real.with_name("not_written_by_the_store.npz")
    shutil.copyfile(real, stale)
    shutil.copyfile(real, foreign)
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert "format version" in report.reset_reason
    assert sorted(report.computed) == sorted(CLIPS)
    assert_complete(index, tech, direct)
    assert not stale.exists()  # the old format's arrays went with its catalogue
    assert foreign.exists()  # a file the store did not write is never deleted


def test_missing_array_file_is_recomputed(built):
    index, tech, direct = built
    npz_of(index, "07_09").unlink()
    assert LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1).computed == ["07_09"]
    assert_complete(index, tech, direct)


def test_store_round_trip_and_refusals(tmp_path):
    store = FeatureStore(tmp_path / "c")
    feats = {"a": np.arange(12.0).reshape(3, 4), "b": np.array([True, False]), "c": np.int32(7)}
    rel = store.write_features("x/1", "k" * 64, "t", "{}", "h" * 64, np.arange(1, 4), feats)
    row = store.feature_rows("k" * 64)["x/1"]
    assert row.file == rel and store.row_is_intact(row)
    frame_map, got = store.load_features(row)
    assert np.array_equal(frame_map, [1, 2, 3]) and got.keys() == feats.keys()
    for k in feats:
        assert np.array_equal(got[k], feats[k]) and got[k].dtype == np.asarray(feats[k]).dtype
    with pytest.raises(TypeError, match="object array"):
        store.write_features("y", "k" * 64, "t", "{}", "h" * 64, np.arange(3), {"bad": np.array([None, 1])})
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".tmp-")]
    (tmp_path / "c" / "plain.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(CorruptEntry):
        read_npz(tmp_path / "c" / "plain.npy")


def test_technique_key_is_canonical():
    a = toy.ToyMean(scale=2.0, threshold=0.1)
    b = toy.ToyMean(threshold=0.1, scale=2.0)
    assert technique_key(a, 30) == technique_key(b, 30)
    assert technique_key(a, 30)[0] != technique_key(toy.ToyMean(), 30)[0]
    assert technique_key(a, 30)[0] != technique_key(a, 60)[0]
    assert canonical_json({"b": np.float64(1.5), "a": (1, 2)}) == '{"a":[1,2],"b":1.5}'


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    from motion_index.indexers.atomic import atomic_write
    target = tmp_path / "a.npz"
    target.write_bytes(b"old")

    def half(f):
        f.write(b"new but")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, half)
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]
    atomic_write(target, lambda f: f.write("new"), binary=False, mode=0o644)
    assert target.read_text() == "new" and (target.stat().st_mode & 0o777) == 0o644


def test_atomic_create_never_replaces_a_file_another_process_made(tmp_path):
    """The cache marker of a new folder: made whole, once; a second maker gets False and the
    first file stays as it was, with no temporary file left."""
    from motion_index.indexers.atomic import atomic_create
    target = tmp_path / "m.json"
    assert atomic_create(target, lambda f: f.write(b"first"), suffix=".json")
    assert not atomic_create(target, lambda f: f.write(b"second"), suffix=".json")
    assert target.read_bytes() == b"first" and sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_features_stored_by_other_code_are_computed_again_and_their_files_removed(built, monkeypatch):
    """An upgrade that changes how features are computed, with the same parameters: the stored
    features are not read back as this code's; the earlier version's files of that technique go,
    those of other parameters stay."""
    from motion_index.indexers import code_version
    index, tech, direct = built
    other = toy.ToyMean(scale=2.0)
    assert len(LibraryIndex(index.library, cache=index.cache_dir).update([other], workers=1).computed) == 3
    arrays = pathlib.Path(index.cache_dir) / "arrays"
    mine = {p for p in arrays.rglob("*.npz") if p.parent.name == technique_key(tech, index.fps)[0][:16]}
    theirs = set(arrays.rglob("*.npz")) - mine
    assert len(mine) == 3 and len(theirs) == 3
    monkeypatch.setattr(code_version, "_DIGEST", "0123456789abcdef")   # another version of the code
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS) and report.reused == 0
    assert_complete(index, tech, direct)
    assert not any(p.exists() for p in mine) and all(p.exists() for p in theirs)
    again = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert again.reused == 3 and not again.computed


def test_a_catalogue_damaged_while_open_is_one_line_then_made_again(built):
    """The catalogue overwritten while an index holds it open (found by probing the panel: an
    internal DatabaseError): the next read says so in one line, the one after opens it again,
    rebuilt, and the index is complete."""
    from motion_index.indexers.library.cache import CacheError
    index, tech, direct = built
    assert len(index.entries(tech, update=False)) == 3          # open and in use
    path = os.path.join(index.cache_dir, CATALOGUE)
    with open(path, "r+b") as f:
        f.write(b"this is not a database" * 64)
    with pytest.raises(CacheError) as info:
        index.entries(tech, update=False)
    assert "damaged while in use" in str(info.value) and index.cache_dir in str(info.value)
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS)
    assert_complete(index, tech, direct)


def test_a_cache_folder_removed_during_a_build_is_not_made_again_behind_the_user(built):
    """Before, the next feature written recreated arrays/ without the marker, and every later build
    refused the folder as not Motion Index's."""
    from motion_index.indexers.library.cache import CacheError
    index, tech, direct = built
    store = index.store
    shutil.rmtree(index.cache_dir)
    with pytest.raises(CacheError, match="removed or emptied while the index was being built"):
        store.write_features("07_09", "k" * 64, tech.name, "{}", "c" * 64, np.arange(3), {"x": np.zeros(3)})
    assert not os.path.exists(index.cache_dir)
    index.close()
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS)   # the next build makes the folder afresh


@pytest.mark.parametrize("form", ["absolute", "relative"])
def test_a_catalogue_row_naming_a_file_outside_the_cache_is_corrupt_and_that_file_untouched(built, tmp_path, form):
    """A crafted catalogue (features.file = a user's file, absolute or ``../``): before, loading read
    that file and clean-up deleted it. Now such a row is corrupt: recomputed, nothing deleted."""
    index, tech, direct = built
    victim = tmp_path / "victim" / "notes.txt"
    victim.parent.mkdir()
    victim.write_text("my notes\n")
    stored = str(victim) if form == "absolute" else os.path.join("..", "victim", "notes.txt")

    def point(*clips):
        con = sqlite3.connect(os.path.join(index.cache_dir, CATALOGUE))
        with con:   # the recorded size matches, so only the name can give the row away
            con.executemany("UPDATE features SET file=?, nbytes=? WHERE clip=?",
                            [(stored, victim.stat().st_size, c) for c in clips])
        con.close()

    point("07_09")
    fresh = LibraryIndex(index.library, cache=index.cache_dir)
    got = {e.clip: e for e in fresh.entries(tech, update=False)}   # loads, finds it corrupt, recomputes
    assert sorted(got) == sorted(CLIPS) and victim.read_text() == "my notes\n"
    assert np.array_equal(got["07_09"].features["mean"], direct["07_09"].features["mean"])
    fresh.close()
    point("07_09", "07_10")
    os.unlink(os.path.join(index.library, "07", "07_10.amc"))   # its row's file would be deleted
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert report.removed == ["07_10"] and report.computed == ["07_09"]
    assert victim.read_text() == "my notes\n"
    assert_complete(index, tech, {c: e for c, e in direct.items() if c != "07_10"})


def test_a_search_after_the_cache_folder_was_removed_leaves_no_folder_without_its_marker(built):
    """A search holding its entries while the cache folder is deleted (a user clearing the cache;
    found by a headless probe) wrote dtw_3d's search values to ``search_state/`` and so made the
    folder again without its marker: every later build refused it as not Motion Index's."""
    from motion_index.indexers import technique
    index, _, _ = built
    tech = technique("dtw_3d")
    index.update([tech], workers=1)
    entries = index.entries(tech, update=False)
    shutil.rmtree(index.cache_dir)
    assert [m.clip for m in index.search("07_09", tech, top=1, entries=entries)] == ["07_09"]
    assert not os.path.exists(index.cache_dir)
    report = LibraryIndex(index.library, cache=index.cache_dir).update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS)


def test_a_folder_left_with_only_the_stores_own_files_is_taken_back(tmp_path, built):
    """What a build or search still writing leaves of a deleted cache folder (arrays and search
    values of the store's naming, no marker) is the program's: the next build uses the folder.
    Anything else there keeps the folder refused and untouched."""
    from motion_index.indexers.library.cache import CacheError
    index, tech, direct = built
    left = tmp_path / "left"
    (left / "arrays" / ("0" * 16)).mkdir(parents=True)
    (left / "arrays" / ("0" * 16) / f"07_09.{'1' * 16}.npz").write_bytes(b"half")
    (left / "search_state").mkdir()
    (left / "search_state" / "two_way-abc123.npz").write_bytes(b"half")
    report = LibraryIndex(index.library, cache=left).update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS)
    assert_complete(LibraryIndex(index.library, cache=left), tech, direct)
    theirs = tmp_path / "theirs"
    (theirs / "arrays" / ("0" * 16)).mkdir(parents=True)
    (theirs / "arrays" / ("0" * 16) / "notes.txt").write_text("mine")
    with pytest.raises(CacheError, match="not made by Motion Index"):
        LibraryIndex(index.library, cache=theirs).update([tech], workers=1)
    assert sorted(p.name for p in theirs.rglob("*")) == sorted(["arrays", "0" * 16, "notes.txt"])


def test_a_catalogue_deleted_while_open_is_named_so_and_the_next_update_makes_it_afresh(built, cmu):
    """sqlite calls a catalogue deleted under an open index "a readonly database": the build said
    the folder was not writable, and said so again at every update of that index (the panel's)."""
    from motion_index.indexers.library.cache import CacheError
    index, tech, direct = built
    os.unlink(os.path.join(index.cache_dir, CATALOGUE))
    lib = pathlib.Path(index.library) / "07"
    shutil.copyfile(cmu / "asfamc" / "07" / "07_09.amc", lib / "07_10.amc")   # a change to write
    with pytest.raises(CacheError) as info:
        index.update([tech], workers=1)
    assert "removed or emptied while in use" in str(info.value) and "not writable" not in str(info.value)
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == sorted(CLIPS)
    assert os.path.isfile(os.path.join(index.cache_dir, CATALOGUE))
