"""Values that pass a reader's or a technique's first look but would have broken later (found by
probing the CLI): implausible frame rates, parameters of the wrong type or size, a skeleton without
size, a motionless query, a damaged score table. Each is refused with one line that names the file
and line or the parameter, before any large allocation."""

import io
import math
import os
import pathlib
import shutil
import signal
import tempfile

import numpy as np
import pytest

from motion_index.indexers import technique
from motion_index.indexers.base import Query
from motion_index.indexers.dtw import _kernels
from motion_index.indexers.evaluation import score_table
from motion_index.indexers.registry import TECHNIQUES, load_all
from motion_index.io_amc import AcclaimError, load_clip
from motion_index.io_amc.bvh import read_bvh
from motion_index.io_amc.bvh_canonical import LISTED_JOINTS, canonical_motion
from motion_index.io_amc.errors import MotionIndexError, ParameterError
from motion_index.indexers.motion_data import motion_data

try:
    from hypothesis import given, settings, strategies as st
except ImportError:   # the property test needs hypothesis (make venv installs it)
    given = None

load_all()


# ---- frame rates a file states -----------------------------------------------------------------

@pytest.mark.parametrize("frame_time, words", [("100", "0.01 frames/s"), ("5e-324", "outside 1-10000"),
                                               ("1e300", "outside 1-10000"), ("1e-300", "outside 1-10000")])
def test_a_bvh_frame_time_outside_1_to_10000_frames_per_second_is_refused_with_its_line(cmu, tmp_path, frame_time, words):
    lines = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1").splitlines()
    at = next(i for i, s in enumerate(lines) if s.startswith("Frame Time"))
    lines[at] = f"Frame Time:\t{frame_time}"
    path = tmp_path / "07_01.bvh"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    with pytest.raises(AcclaimError) as info:
        read_bvh(path)
    assert info.value.line == at + 1 and str(path) in str(info.value) and words in str(info.value)


def test_the_edges_of_the_bvh_frame_rate_range_are_read(cmu, tmp_path):
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1")
    for frame_time, fps in (("1", 1.0), ("0.0001", 10000.0)):
        path = tmp_path / f"r{fps:g}.bvh"
        path.write_text("\n".join(f"Frame Time:\t{frame_time}" if s.startswith("Frame Time") else s
                                  for s in text.splitlines()) + "\n", encoding="latin-1")
        assert read_bvh(path).fps == fps


@pytest.mark.parametrize("rate", ["0.01", "0", "20000"])
def test_an_asf_stating_an_implausible_frame_rate_is_refused_with_its_line(cmu, tmp_path, rate):
    asf = (cmu / "asfamc" / "07" / "07.asf").read_text(encoding="latin-1").splitlines()
    at = next(i for i, s in enumerate(asf) if s.startswith(":documentation"))
    asf[at] = f":documentation fps:{rate}"
    (tmp_path / "07.asf").write_text("\n".join(asf) + "\n", encoding="latin-1")
    shutil.copy(cmu / "asfamc" / "07" / "07_01.amc", tmp_path / "07_01.amc")
    with pytest.raises(AcclaimError) as info:
        load_clip(tmp_path / "07_01.amc")
    assert info.value.line == at + 1 and "07.asf" in str(info.value) and "outside 1-10000" in str(info.value)


def test_a_bvh_whose_offsets_are_all_zero_is_refused_naming_the_file(cmu, tmp_path):
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1").splitlines()
    text = [s.split("OFFSET")[0] + "OFFSET 0 0 0" if s.strip().startswith("OFFSET") else s for s in text]
    path = tmp_path / "flat.bvh"
    path.write_text("\n".join(text) + "\n", encoding="latin-1")
    with pytest.raises(AcclaimError) as info:
        canonical_motion(read_bvh(path))
    assert "flat.bvh" in str(info.value) and "no size" in str(info.value)


def test_an_unknown_bvh_skeleton_names_a_bounded_number_of_its_joints(tmp_path):
    joints = 500
    body = "".join(f"\tJOINT Bone{i}\n\t{{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
                   f"\t\tEnd Site\n\t\t{{\n\t\t\tOFFSET 0 1 0\n\t\t}}\n\t}}\n" for i in range(joints))
    text = ("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
            "Xrotation Yrotation\n" + body + "}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n"
            + " ".join(["0"] * (6 + 3 * joints)) + "\n")
    path = tmp_path / "wide.bvh"
    path.write_text(text)
    with pytest.raises(AcclaimError) as info:
        canonical_motion(read_bvh(path))
    msg = str(info.value)
    assert "unknown skeleton" in msg and "Bone0" in msg and f"Bone{joints - 1}," not in msg
    assert f"and {joints - LISTED_JOINTS} more" in msg and len(msg) < 2000


def test_a_joints_list_of_thousands_of_unknown_names_is_a_short_message():
    """--joints of 15,000 unknown names was echoed whole: a 109 KB error line."""
    from motion_index.indexers.body_parts import resolve_joints
    names = [f"x{i}" for i in range(15000)]
    with pytest.raises(ParameterError) as info:
        resolve_joints(["root", "lfemur"], ",".join(names))
    msg = str(info.value)
    assert msg.startswith("unknown body part or bone(s): x0, x1,") and "x39 and 14960 more; parts: all" in msg
    assert len(msg) < 1000
    with pytest.raises(ParameterError, match=r"none of the bones lfemur is in this skeleton"):
        resolve_joints(["root"], ["lfemur"])


# ---- technique parameters: one check over every technique ---------------------------------------

def _wrong_values(name, key, default):
    """Values of the wrong kind for parameter ``key`` (whose default is ``default``)."""
    cls = TECHNIQUES[name]
    if key in cls.kinds:
        return [[1, 2], {"a": 1}] if cls.kinds[key] != "optional names" else [1, 0.5, True, "walk", []]
    if isinstance(default, bool):
        return [1, "yes", [True]]
    if isinstance(default, str):
        return [1, [default], None]
    if isinstance(default, (int, float)):
        out = ["x", [1], None, True, {}]
        if isinstance(default, int):
            out.append(float(default) + 0.5)
        low, high = cls.limits.get(key, (-math.inf, math.inf))
        out += [v for v in (low - 1, high * 10 + 1, 1e308, -1e308) if math.isfinite(v) and not low <= v <= high]
        return out
    return []


# the package's techniques (other test modules register toys of their own)
SHIPPED = sorted(n for n, cls in TECHNIQUES.items() if cls.__module__.startswith("motion_index.indexers."))
CASES = [(n, k, v) for n in SHIPPED for k, d in sorted(TECHNIQUES[n].defaults.items())
         for v in _wrong_values(n, k, d)]


def test_every_technique_is_checked():
    assert {n for n, _, _ in CASES} == set(SHIPPED) >= {"pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion"}
    assert len(CASES) > 100


@pytest.mark.parametrize("name, key, value", CASES, ids=[f"{n}-{k}-{v!r}"[:60] for n, k, v in CASES])
def test_a_parameter_of_the_wrong_kind_or_size_is_refused_naming_it(name, key, value):
    with pytest.raises(ParameterError) as info:
        technique(name, **{key: value})
    assert f"{name}: " in str(info.value) and key in str(info.value)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_default_passes_its_own_check(name):
    t = technique(name, **TECHNIQUES[name].defaults)
    assert t.params == {**TECHNIQUES[name].defaults}


def test_the_limits_name_only_parameters_that_exist():
    for name, cls in [(n, TECHNIQUES[n]) for n in SHIPPED]:
        assert set(cls.limits) <= set(cls.defaults), name
        assert set(cls.kinds) <= set(cls.defaults), name


# ---- the band of banded subsequence DTW ---------------------------------------------------------

def _brute_banded(C, r):
    """Subsequence DTW cost where a path's column may drift at most r from the diagonal through
    its start: every start column s, a plain DP over cells with |j - s - i| <= r."""
    n, m = C.shape
    best = np.inf
    for s in range(m):
        D = np.full((n, m), np.inf)
        for i in range(n):
            for j in range(s, m):
                if abs((j - s) - i) > r:
                    continue
                if i == 0 and j == s:
                    D[i, j] = C[i, j]
                    continue
                prev = min(D[i - 1, j - 1] if i and j > s else np.inf, D[i - 1, j] if i else np.inf,
                           D[i, j - 1] if j > s else np.inf)
                D[i, j] = C[i, j] + prev
        best = min(best, D[-1].min())
    return best


def test_a_band_wider_than_any_path_can_drift_is_that_band():
    rng = np.random.default_rng(3)
    C = rng.random((6, 9))
    for r in (0, 1, 3, 8, 50, 10 ** 9):
        cost, path = _kernels.backtrack_banded(C, r)
        assert cost == pytest.approx(_brute_banded(C, min(r, 8)))
        assert sum(C[i, j] for i, j in path) == pytest.approx(cost)
    assert _kernels.backtrack_banded(C, 10 ** 9)[0] == pytest.approx(_kernels.dtw(C, subsequence=True)[0])


def test_a_band_whose_layers_would_not_fit_in_memory_is_refused_naming_it(monkeypatch):
    monkeypatch.setattr(_kernels, "MAX_BAND_CELLS", 1000)
    C = np.ones((10, 20))
    assert np.isfinite(_kernels.backtrack_banded(C, 1)[0])    # 10 x 20 x 3 = 600 cells
    with pytest.raises(ParameterError) as info:
        _kernels.backtrack_banded(C, 5)                       # 10 x 20 x 11 = 2200 cells
    assert "band=5" in str(info.value) and "at most 2 frames" in str(info.value)
    with pytest.raises(ParameterError) as info:               # the band asked for, not the one it is cut to
        _kernels.backtrack_banded(C, 10 ** 9)
    assert "band=1000000000" in str(info.value)


# ---- a query without motion ---------------------------------------------------------------------

@pytest.mark.parametrize("name", ["pca_svd", "ppca"])
def test_a_motionless_query_is_refused_by_the_segmentation_techniques(amc_path, name):
    data = motion_data(load_clip(amc_path("07_01")))
    still = type(data)(data.joint_names, np.repeat(data.positions[:1], 200, axis=0),
                       np.repeat(data.world[:1], 200, axis=0), np.repeat(data.local[:1], 200, axis=0),
                       data.fps, np.arange(1, 201), data.rest_offsets, "still", data.parents)
    tech = technique(name)
    library = [score_table_entry(tech, data)]
    with pytest.raises(ParameterError) as info:
        tech.search(Query(still), library, top=3)
    assert "does not move" in str(info.value)
    assert tech.search(Query(data), library, top=3)   # the moving clip is searched as before


def score_table_entry(tech, data):
    from motion_index.indexers.entries import Entry
    return Entry("07_01", "07_01.amc", tech.features(data), data.frame_map, data.frame_count)


# ---- a damaged score table ----------------------------------------------------------------------

SEGS = [score_table.Segment("q1", "07_01", 1, 30)]


def _table():
    return score_table.ScoreTable("toy", ["07_01", "07_02"], SEGS, np.array([[1.0, 0.5]]),
                                  np.array([[True, False]]), 0.1)


@pytest.mark.parametrize("damage", ["truncate", "shape"])
def test_a_damaged_score_table_is_computed_again(tmp_path, damage):
    entries = [type("E", (), {"clip": c})() for c in ("07_01", "07_02")]
    calls = []

    def compute():
        calls.append(1)
        return _table()

    first = score_table.cached_table(str(tmp_path), "toy", {}, entries, SEGS, compute)
    (path,) = tmp_path.glob("toy-*.npz")
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:300])
    else:
        bad = _table()
        bad.good = bad.good[:, :1]
        score_table.save_table(str(path), bad)
    again = score_table.cached_table(str(tmp_path), "toy", {}, entries, SEGS, compute)
    assert len(calls) == 2 and np.array_equal(again.good, first.good)
    assert score_table.cached_table(str(tmp_path), "toy", {}, entries, SEGS, compute).good.shape == (1, 2)
    assert len(calls) == 2   # the replaced table is read


ENTRIES = [type("E", (), {"clip": c})() for c in ("07_01", "07_02")]


def _table_path(folder):
    return os.path.join(folder, f"toy-{score_table.table_key('toy', {}, ['07_01', '07_02'], SEGS)}.npz")


@pytest.mark.parametrize("kind", ["folder", "link to a user's file", "dangling link", "fifo"])
def test_a_file_at_a_tables_name_that_is_no_table_file_is_refused_and_left_alone(tmp_path, kind):
    """Before: a folder was computed and then not saved (IsADirectoryError), a link was replaced
    by a table, a FIFO blocked the run for ever. Now each is refused before it is opened."""
    path = pathlib.Path(_table_path(str(tmp_path)))
    mine = tmp_path / "mine.txt"
    mine.write_text("a user's file\n")
    if kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to(mine if kind.startswith("link") else tmp_path / "nowhere")

    class Blocked(Exception):   # not an OSError, which the old code caught
        pass

    def expire(signum, frame):
        raise Blocked("the FIFO was opened, and the read blocked")
    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(5)
    try:
        with pytest.raises(MotionIndexError) as info:
            score_table.cached_table(str(tmp_path), "toy", {}, ENTRIES, SEGS, _table)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert str(path) in str(info.value) and "not a score table this program wrote" in str(info.value)
    assert os.path.lexists(path) and mine.read_text() == "a user's file\n"
    assert path.is_dir() if kind == "folder" else path.is_fifo() if kind == "fifo" else path.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["mine.txt", path.name])


def _saved_table_bytes():
    with tempfile.TemporaryDirectory() as d:
        score_table.save_table(os.path.join(d, "t.npz"), _table())
        return pathlib.Path(d, "t.npz").read_bytes()


if given is not None:
    VALID = _saved_table_bytes()
    _T = _table()
    _ARRAYS = dict(clips=np.array(_T.clips), segments=np.array([["q1", "07_01", "1", "30"]]), good=_T.good,
                   match=_T.match, seconds=np.array(0.1), technique=np.array("toy"))
    def _our_form(data):
        """Whether ``data`` begins as np.savez writes a table: a zip whose first member is clips.npy."""
        return data[:4] == b"PK\x03\x04" and data[26:28] == b"\x09\x00" and data[30:39] == b"clips.npy"

    _WRONG = [None, "text", "float", "int", "0-d", "3-d", "object"]

    def _wrong(a, how):
        if how == "text":
            return a.astype(str)
        if how in ("float", "int"):
            return np.zeros(a.shape, float if how == "float" else int)
        if how == "0-d":
            return np.array(a.flat[0]) if a.size else np.array(0)
        if how == "3-d":
            return a.reshape((1,) * 3 + a.shape)
        return np.array([object(), 1], dtype=object)   # pickled on saving; allow_pickle=False refuses it

    @st.composite
    def table_files(draw):
        """A saved table with up to three byte edits (cut, set, insert, drop), an npz of the
        table's arrays with some of them missing or of another type or shape, or any bytes."""
        kind = draw(st.sampled_from(["edited", "crafted", "bytes"]))
        if kind == "bytes":
            return kind, draw(st.binary(max_size=300))
        if kind == "crafted":
            arrays = {}
            for k, a in _ARRAYS.items():
                how = draw(st.sampled_from(["ours", "ours"] + _WRONG))
                if how != "ours" and how is not None:
                    arrays[k] = _wrong(a, how)
                elif how == "ours":
                    arrays[k] = a
            if draw(st.booleans()):
                arrays = dict(reversed(list(arrays.items())))
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            return kind, buf.getvalue()
        data = bytearray(VALID)
        for _ in range(draw(st.integers(1, 3))):
            if not data:
                break
            op, i = draw(st.sampled_from(["cut", "set", "insert", "drop"])), draw(st.integers(0, len(data) - 1))
            if op == "cut":
                del data[i:]
            elif op == "set":
                data[i] = draw(st.integers(0, 255))
            elif op == "insert":
                data[i:i] = draw(st.binary(min_size=1, max_size=8))
            else:
                del data[i:i + draw(st.integers(1, 64))]
        return kind, bytes(data)

    @settings(derandomize=True, max_examples=300, deadline=None, database=None)
    @given(table_files())
    def test_any_bytes_at_a_tables_name_give_a_table_or_one_line_and_are_replaced_only_in_our_form(case):
        """Whatever the file holds: a table of the right clips, queries and types (the file's own
        when it checks out, else computed again and the file replaced, only when it begins as
        save_table's files do) or one ScoreTableError line naming it, the file left as it was.
        Before: TypeError tracebacks (an .npy, a 1-d segments or 2-element seconds array), text
        scores read as a table, a user's file replaced."""
        kind, data = case
        with tempfile.TemporaryDirectory() as d:
            path = _table_path(d)
            pathlib.Path(path).write_bytes(data)
            try:
                got = score_table.cached_table(d, "toy", {}, ENTRIES, SEGS, _table)
            except MotionIndexError as e:
                assert path in str(e) and len(str(e).splitlines()) == 1
                assert pathlib.Path(path).read_bytes() == data and os.listdir(d) == [os.path.basename(path)]
                assert not _our_form(data)   # a file in our form is never refused
                return
            assert got.clips == _T.clips and got.segments == SEGS
            assert got.good.dtype.kind == "f" and got.match.dtype == bool and got.good.shape == got.match.shape == (1, 2)
            if pathlib.Path(path).read_bytes() == data:   # read as it is
                if kind == "edited":   # every member's checksum held: the scores are the saved ones
                    assert np.array_equal(got.good, _T.good) and np.array_equal(got.match, _T.match)
            else:   # replaced: only a file in save_table's form, and by the computed table
                assert _our_form(data) and np.array_equal(got.good, _T.good)
                assert np.array_equal(score_table.load_table(path).good, _T.good)


# ---- a clip of another skeleton in a CMU library ------------------------------------------------

HAND_ASF = """:version 1.10
:name hand
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name rwrist
     direction -1 0 0
     length 1.7
     axis 0 0 0 XYZ
    dof ry
  end
  begin
     id 2
     name rhand
     direction -1 0 0
     length 0.6
     axis 0 0 0 XYZ
    dof rx rz
  end
:hierarchy
  begin
    root rwrist
    rwrist rhand
  end
"""


@pytest.mark.parametrize("name", ["dtw_3d", "dtw_quat", "pca_svd", "ppca", "features", "fusion"])
def test_a_clip_of_another_skeleton_is_skipped_naming_its_missing_joints_and_the_rest_is_searched(cmu, tmp_path, name):
    """A hand skeleton beside CMU clips: before, dtw_3d and dtw_quat stopped every search of the
    library with an IndexError, pca_svd and ppca refused every search."""
    from motion_index.indexers.library.index import LibraryIndex
    lib = tmp_path / "lib"
    (lib / "07").mkdir(parents=True)
    for f in ("07.asf", "07_01.amc", "07_02.amc"):
        shutil.copy(cmu / "asfamc" / "07" / f, lib / "07" / f)
    (lib / "hand").mkdir()
    (lib / "hand" / "hand.asf").write_text(HAND_ASF)
    frames = "".join(f"{k}\nroot 0 {k} 0 0 0 0\nrwrist {5 * k}\nrhand {k} {k}\n" for k in range(1, 41))
    (lib / "hand" / "hand_01.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n" + frames)
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    tech = technique(name)
    report = index.update([tech], workers=1)
    (skip,) = [s for s in report.skipped if "hand_01" in s.path]
    assert "has no joint(s)" in skip.reason or "CMU bones" in skip.reason, skip.reason
    assert "Error:" not in skip.reason          # a reason for the user, not an exception's type
    got = index.search("07_01", tech, top=3)
    assert {m.clip for m in got} == {"07_01", "07_02"}


@pytest.mark.parametrize("name", ["dtw_3d", "dtw_quat"])
def test_a_max_query_seconds_under_half_a_frame_is_a_window_of_one_frame(cmu, tmp_path, name):
    """``max_query_seconds=0.01`` passes the parameter check (0 to 3600) but rounds to a window of
    no frame at 30 frames/s: dtw_3d's two-way search gave numpy's ``cannot reshape array of size 0``
    (exit 70, found by a headless probe) and dtw_quat searched the whole query instead. It is now a
    window of one frame, as one frame's length (1/30 s) asks."""
    from motion_index.indexers.library.index import LibraryIndex
    from motion_index_test_library import make_library  # noqa: E402  (tests/library_copies.py)
    lib = make_library(cmu, tmp_path / "lib", {"07": ["07_01", "07_02"], "09": ["09_06"]})
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))

    def ranking(seconds):
        found = index.search("07_01:1-50", technique(name, max_query_seconds=seconds), top=None)
        return [(m.clip, m.score, m.start, m.end) for m in found]

    one_frame = ranking(1 / 30)
    assert all(m[3] - m[2] <= 4 for m in one_frame), one_frame   # matches of a one-frame query
    assert ranking(0.01) == one_frame


def test_a_ppca_k_of_one_frame_at_the_library_rate_models_two_frames(cmu):
    """ppca's k is counted at 120 frames/s; k from 2 to 5 passes the check (at least 2) but is one
    frame at the library's 30: a model without variance, whose curve overflowed (numpy's `overflow
    encountered in divide` on every build, NaN values in the curve the boundaries are cut on; found
    by a headless probe). Such a k now models 2 frames, as k=6 (2 frames at 30 frames/s) does."""
    import warnings
    from motion_index.indexers.entries import entries_from_paths
    paths = [cmu / "asfamc" / "07" / "07_01.amc", cmu / "asfamc" / "09" / "09_06.amc"]
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        small = entries_from_paths(technique("ppca", k=2), paths)
    assert not [w for w in seen if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in seen]
    two_frames = entries_from_paths(technique("ppca", k=6), paths)
    for a, b in zip(small, two_frames):
        assert a.features.keys() == b.features.keys()
        for key in a.features:
            assert np.array_equal(a.features[key], b.features[key]), key
