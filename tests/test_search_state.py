"""dtw_3d's two-way statistics and hubness kept beside the feature cache
(indexers/library/search_state.py): a later session reads them back and ranks exactly as the
first; a changed clip, a damaged or hostile file, or another parameter set is computed again."""

import os
import shutil

import numpy as np
import pytest

from motion_index.indexers import technique
from motion_index.indexers.library.index import LibraryIndex

from motion_index_test_library import make_library  # noqa: E402  (tests/library_copies.py)

CLIPS = {"07": ["07_09", "07_10", "07_11", "07_01"], "09": ["09_06"], "02": ["02_02"], "35": ["35_01", "35_02"]}


@pytest.fixture
def lib(cmu, tmp_path):
    return make_library(cmu, tmp_path / "lib", CLIPS), tmp_path / "cache"


def files(cache):
    folder = cache / "search_state"
    return sorted(os.listdir(folder)) if folder.is_dir() else []


def ranking(index, tech, query="35_01"):
    return [(m.clip, m.score, m.start, m.end) for m in index.search(query, tech, top=5)]


def known(index, tech):
    state = index.prepare(tech, index.entries(tech)).state.two_way
    return int(np.isfinite(state.mu).sum()), int(np.isfinite(state.hub).sum())


def test_a_later_session_reads_the_values_and_ranks_the_same(lib):
    root, cache = lib
    tech = technique("dtw_3d")
    first = ranking(LibraryIndex(str(root), cache=str(cache)), tech)
    assert len(files(cache)) == 1
    later = LibraryIndex(str(root), cache=str(cache))
    assert known(later, tech) == (8, 8)          # every clip was a candidate of the first search
    assert ranking(later, tech) == first
    fresh = LibraryIndex(str(root), cache=str(cache))   # the same without the stored values
    for f in files(cache):
        os.unlink(cache / "search_state" / f)
    assert known(fresh, tech) == (0, 0)
    assert ranking(fresh, tech) == first


def test_the_pose_weight_shares_the_values_and_ranks_as_without_them(lib):
    """The stored values do not depend on ``poses``: another pose weight reads them back, and
    ranks as the same weight does from scratch."""
    root, cache = lib
    ranking(LibraryIndex(str(root), cache=str(cache)), technique("dtw_3d"))
    other = technique("dtw_3d", poses=0.5)
    later = LibraryIndex(str(root), cache=str(cache))
    assert known(later, other) == (8, 8)
    got = ranking(later, other)
    assert len(files(cache)) == 1
    for f in files(cache):
        os.unlink(cache / "search_state" / f)
    assert ranking(LibraryIndex(str(root), cache=str(cache)), other) == got


def test_other_parameters_and_a_changed_clip_get_their_own_values(lib):
    root, cache = lib
    ranking(LibraryIndex(str(root), cache=str(cache)), technique("dtw_3d"))
    ranking(LibraryIndex(str(root), cache=str(cache)), technique("dtw_3d", hub=0.75))
    assert len(files(cache)) == 2
    amc = root / "02" / "02_02.amc"                  # a hub and reference clip here: new content
    amc.write_bytes(b"# edited\n" + amc.read_bytes())
    index = LibraryIndex(str(root), cache=str(cache))
    assert known(index, technique("dtw_3d")) == (0, 0)
    ranking(index, technique("dtw_3d"))
    assert len(files(cache)) == 3


@pytest.mark.parametrize("damage", ["garbage", "objects", "shapes"])
def test_a_damaged_or_hostile_file_is_ignored_and_written_again(lib, damage):
    root, cache = lib
    tech = technique("dtw_3d")
    first = ranking(LibraryIndex(str(root), cache=str(cache)), tech)
    (name,) = files(cache)
    path = cache / "search_state" / name
    if damage == "garbage":
        path.write_bytes(b"PK\x03\x04 not a zip at all")
    elif damage == "objects":       # a pickled array: np.load(allow_pickle=False) refuses it
        with open(path, "wb") as f:
            np.savez(f, clips=np.array(["02_02"], dtype=object), content=np.array(["x"]), mu=np.zeros(1),
                     sd=np.ones(1), hub=np.zeros(1))
    else:
        with open(path, "wb") as f:
            np.savez(f, clips=np.array(["02_02", "07_01"]), content=np.array(["x"]), mu=np.zeros(3),
                     sd=np.ones(1), hub=np.zeros((2, 2)))
    index = LibraryIndex(str(root), cache=str(cache))
    assert known(index, tech) == (0, 0)
    assert ranking(index, tech) == first
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (8, 8)   # written again


def test_only_this_modules_files_are_pruned(lib):
    from motion_index.indexers.library import search_state
    root, cache = lib
    index = LibraryIndex(str(root), cache=str(cache))
    ranking(index, technique("dtw_3d"))
    folder = cache / "search_state"
    (folder / "notes.txt").write_text("mine")
    for a in range(search_state.KEEP + 2):
        ranking(index, technique("dtw_3d", hub=0.05 * (a + 1)))
    names = files(cache)
    assert "notes.txt" in names
    assert len([n for n in names if n.startswith(search_state.PREFIX)]) == search_state.KEEP


def test_a_cache_that_cannot_take_the_values_only_costs_the_recomputation(lib):
    root, cache = lib
    tech = technique("dtw_3d")
    first = ranking(LibraryIndex(str(root), cache=str(cache)), tech)
    for f in files(cache):
        os.unlink(cache / "search_state" / f)
    os.rmdir(cache / "search_state")
    (cache / "search_state").write_text("a file where the folder would be")   # every write fails
    index = LibraryIndex(str(root), cache=str(cache))
    assert ranking(index, tech) == first
    assert ranking(index, tech) == first                        # the session keeps its values
    assert (cache / "search_state").read_text() == "a file where the folder would be"


def test_warm_computes_every_clip_once_and_later_searches_rank_the_same(lib):
    root, cache = lib
    tech = technique("dtw_3d")
    cold = ranking(LibraryIndex(str(root), cache=str(cache) + "-cold"), tech)
    index = LibraryIndex(str(root), cache=str(cache))
    index.update([tech])
    assert index.warm(tech) == 8
    assert index.warm(tech) == 0
    assert index.warm(technique("features")) == 0             # nothing of the kind to compute
    later = LibraryIndex(str(root), cache=str(cache))
    assert known(later, tech) == (8, 8)
    assert ranking(later, tech) == cold


def test_the_index_command_warms_unless_told_not_to(lib):
    import subprocess
    import sys
    root, cache = lib

    def index(*extra):
        r = subprocess.run([sys.executable, "-m", "motion_index", "index", "--library", str(root), "--cache",
                            str(cache), "--technique", "dtw_3d", *extra], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        return r.stdout
    out = index("--no-warm")
    assert "search values" not in out
    assert known(LibraryIndex(str(root), cache=str(cache)), technique("dtw_3d")) == (0, 0)
    out = index()                                    # the default: as the panel's Build Index
    assert "search values of 8 clip(s) prepared" in out
    assert known(LibraryIndex(str(root), cache=str(cache)), technique("dtw_3d")) == (8, 8)


def test_a_warm_reports_its_batches_and_a_cancel_keeps_what_is_done(lib, monkeypatch):
    from motion_index.indexers.dtw import technique as dtw_technique
    monkeypatch.setattr(dtw_technique, "WARM_BATCH", 3)
    root, cache = lib
    tech = technique("dtw_3d")
    index = LibraryIndex(str(root), cache=str(cache))
    index.update([tech])
    seen = []
    assert index.warm(tech, progress=lambda done, total: seen.append((done, total)),
                      cancel=lambda: len(seen) >= 1) == 3       # stops after the first batch
    assert seen == [(3, 8)]
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (3, 3)   # what was done is stored
    seen.clear()
    later = LibraryIndex(str(root), cache=str(cache))
    assert later.warm(tech, progress=lambda done, total: seen.append((done, total))) == 5
    assert seen == [(3, 5), (5, 5)]
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (8, 8)


def test_a_build_that_warms_reports_it_and_a_cancelled_warm_keeps_the_index(lib):
    root, cache = lib
    tech = technique("dtw_3d")
    steps = []
    report = LibraryIndex(str(root), cache=str(cache)).update(
        [tech], workers=1, warm=True, progress=lambda done, total, clip: steps.append(clip))
    assert report.warmed == 8 and not report.cancelled and not report.warm_note
    assert "search values of 8 clip(s) prepared" in report.headline()
    assert steps[-1] == "search values" and steps.count("search values") == 1 and len(steps) == 9
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (8, 8)
    import threading
    other = technique("dtw_3d", proportions="size")     # features to compute, then a cancel
    stop = threading.Event()
    index = LibraryIndex(str(root), cache=str(cache))
    report = index.update([other], workers=1, warm=True, cancel=stop,
                          progress=lambda done, total, clip: stop.set() if done == total else None)
    assert not report.cancelled and len(report.computed) == 8
    assert report.warmed == 0 and "cancelled" in report.warm_note and "cancelled" in report.headline()
    assert len(index.entries(other, update=False)) == 8
    assert known(index, other) == (0, 0)


def test_fusion_warms_and_stores_its_members_values(lib):
    root, cache = lib
    fusion, alone = technique("fusion"), technique("dtw_3d")
    cold = ranking(LibraryIndex(str(root), cache=str(cache) + "-cold"), fusion)
    report = LibraryIndex(str(root), cache=str(cache)).update([fusion], workers=1, warm=True)
    assert report.warmed == 8 and "search values of 8 clip(s) prepared" in report.headline()
    later = LibraryIndex(str(root), cache=str(cache))
    views = later.prepare(fusion, later.entries(fusion)).state
    member = views[[m.name for m in fusion.members].index("dtw_3d")].state.two_way
    assert np.isfinite(member.mu).all() and np.isfinite(member.hub).all()   # read back, not computed
    assert known(later, alone) == (8, 8)         # the member's file is dtw_3d's own
    assert ranking(later, fusion) == cold
    assert LibraryIndex(str(root), cache=str(cache)).warm(fusion) == 0


def test_values_stored_by_other_code_are_not_read(lib, monkeypatch):
    """After an upgrade the stored two-way values are computed again (they depend on the code as
    much as on the parameters), and rank as a fresh computation does."""
    from motion_index.indexers import code_version
    root, cache = lib
    tech = technique("dtw_3d")
    first = ranking(LibraryIndex(str(root), cache=str(cache)), tech)
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (8, 8)
    monkeypatch.setattr(code_version, "_DIGEST", "0123456789abcdef")
    assert known(LibraryIndex(str(root), cache=str(cache)), tech) == (0, 0)
    assert ranking(LibraryIndex(str(root), cache=str(cache)), tech) == first


def test_a_changed_library_gets_a_new_state_without_the_kept_active_parts(lib, cmu):
    """The candidates' active parts are kept on the two-way state, which the index builds again when
    the entries change: a clip whose motion changed is cut again, and the ranking is a fresh
    index's; unchanged entries keep the state and its parts."""
    root, cache = lib
    tech = technique("dtw_3d")
    index = LibraryIndex(str(root), cache=str(cache))
    first = ranking(index, tech)
    old = index.prepare(tech, index.entries(tech)).state.two_way
    assert len(old._active) == 8                 # every clip was a candidate
    assert ranking(index, tech) == first and index.prepare(tech, index.entries(tech)).state.two_way is old
    shutil.copyfile(cmu / "asfamc" / "07" / "07_02.amc", root / "07" / "07_09.amc")   # other motion, same skeleton
    got = ranking(index, tech)
    new = index.prepare(tech, index.entries(tech)).state.two_way
    assert new is not old and len(new._active) == 8
    fresh = LibraryIndex(str(root), cache=str(cache.parent / "fresh"))
    fresh.prepare(tech, fresh.entries(tech)).state.two_way._active.clear()   # nothing kept, whatever shares it
    assert got == ranking(fresh, tech)
    assert got != first
