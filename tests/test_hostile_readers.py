"""Issue 11, readers: hostile and unlucky ASF, AMC, labels and queries files are read or rejected
with file:line: reason, never a bare traceback, a hang or an unbounded read."""

import os
import shutil
import threading
import warnings

import numpy as np
import pytest

from motion_index.indexers.library.labels import LabelsError, read_labels, read_queries
from motion_index.io_amc import AcclaimError, load_clip
from motion_index.io_amc.amc import read_amc
from motion_index.io_amc.asf import read_asf
from motion_index.io_amc.errors import MotionIndexError
from motion_index.io_amc.textfile import TextEncodingWarning


@pytest.fixture
def s07(cmu, tmp_path):
    """(folder, ASF text, AMC lines) of a private copy of subject 07 with clip 07_01."""
    src = cmu / "asfamc" / "07"
    shutil.copy(src / "07.asf", tmp_path / "07.asf")
    shutil.copy(src / "07_01.amc", tmp_path / "07_01.amc")
    asf = (src / "07.asf").read_text(encoding="latin-1")
    lines = (src / "07_01.amc").read_text(encoding="latin-1").splitlines()
    return tmp_path, asf, lines


def frame_lines(lines):
    return [i for i, s in enumerate(lines) if s.strip().isdigit()]


def rejected(call, *args, line=None, words=(), path=None, error=AcclaimError):
    with pytest.raises(error) as info:
        call(*args)
    err = info.value
    text = str(err)
    if path is not None:
        assert str(path) in text, text
    if line is not None:
        assert err.line == line, text
    for w in words:
        assert w in text, text
    return err


# ---- item 2: a frame number that overflows --------------------------------------------------

def test_huge_frame_number_is_rejected_with_its_line(s07):
    folder, _, lines = s07
    heads = frame_lines(lines)
    lines[heads[-1]] = "99999999999999999999999"
    (folder / "07_01.amc").write_text("\n".join(lines) + "\n")
    rejected(load_clip, folder / "07_01.amc", line=heads[-1] + 1, words=("too large",), path=folder / "07_01.amc")


# ---- item 11: skipping frame numbers are rejected (never read as contiguous time) -------------

def test_skipping_frame_numbers_are_rejected_with_the_gap(s07):
    folder, _, lines = s07
    heads = frame_lines(lines)
    block = heads[1] - heads[0]
    # frames 1-5 then 8-20: drop the blocks of frames 6 and 7
    cut = lines[:heads[5]] + lines[heads[7]:heads[20]]
    (folder / "07_01.amc").write_text("\n".join(cut) + "\n")
    err = rejected(load_clip, folder / "07_01.amc", line=heads[5] + 1, words=("frames 6-7 are missing",))
    assert block == 30 and err.path == str(folder / "07_01.amc")
    # one frame missing is named as one frame
    cut = lines[:heads[5]] + lines[heads[6]:heads[20]]
    (folder / "07_01.amc").write_text("\n".join(cut) + "\n")
    rejected(load_clip, folder / "07_01.amc", line=heads[5] + 1, words=("follows frame 5: frame 6 is missing",))


def test_superscript_digit_frame_number_names_file_and_line(s07):
    folder, _, lines = s07
    heads = frame_lines(lines)
    lines[heads[3]] = "\u00b2"
    (folder / "07_01.amc").write_bytes(("\n".join(lines) + "\n").encode("utf-8"))
    rejected(load_clip, folder / "07_01.amc", line=heads[3] + 1, words=("not a frame number",))


# ---- item 5 and 11: UTF-8 with BOM, Latin-1 fallback with a warning ------------------------

def test_utf8_bom_asf_and_amc_read_like_the_originals(s07, cmu):
    folder, asf, lines = s07
    ref = load_clip(cmu / "asfamc" / "07" / "07_01.amc")
    (folder / "07.asf").write_bytes(b"\xef\xbb\xbf" + asf.encode("utf-8"))
    (folder / "07_01.amc").write_bytes(b"\xef\xbb\xbf" + ("\n".join(lines) + "\n").encode("utf-8"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = load_clip(folder / "07_01.amc")
    assert np.array_equal(got.rotations, ref.rotations) and np.array_equal(got.translation, ref.translation)


def test_latin1_asf_falls_back_with_a_warning_naming_the_file(s07):
    folder, asf, _ = s07
    asf = asf.replace(":name VICON", ":name VICON caf\u00e9", 1)
    assert "caf\u00e9" in asf
    (folder / "07.asf").write_bytes(asf.encode("latin-1"))
    with pytest.warns(TextEncodingWarning, match="07.asf"):
        skel = read_asf(folder / "07.asf")
    assert skel.name.endswith("caf\u00e9")


def test_utf8_bone_name_is_kept(s07):
    folder, asf, lines = s07
    (folder / "07.asf").write_bytes(asf.replace("lhipjoint", "h\u00fcfte").encode("utf-8"))
    skel = read_asf(folder / "07.asf")
    assert "h\u00fcfte" in skel.bone_names


LABELS = "clip\tsubject\tframes\tfps\tcmu_description\tclasses\n07_01\t07\t316\t120\tmarche rapide {}\twalk\n"
QUERIES = "query\tclip\tstart_frame\tend_frame\tclass\nq {}\t07_01\t1\t100\twalk\n"


@pytest.mark.parametrize("reader,text", [(read_labels, LABELS), (read_queries, QUERIES)])
def test_tables_in_latin1_and_with_bom(tmp_path, reader, text):
    path = tmp_path / "t.tsv"
    path.write_bytes(text.format("\u00e9t\u00e9").encode("latin-1"))
    with pytest.warns(TextEncodingWarning, match=r"t\.tsv:2"):
        latin = reader(path)
    path.write_bytes(b"\xef\xbb\xbf" + text.format("\u00e9t\u00e9").encode("utf-8"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        utf = reader(path)
    assert latin == utf
    assert "\u00e9t\u00e9" in (utf["07_01"].description if reader is read_labels else utf[0].name)


def test_binary_table_names_the_file(tmp_path):
    path = tmp_path / "labels.tsv"
    path.write_bytes(b"clip\tclasses\n\0\0\0")
    rejected(read_labels, path, error=LabelsError, path=path, words=("binary",))


# ---- item 7: numbers finite and in range -------------------------------------------------------

@pytest.mark.parametrize("old,new,words", [
    ("length 0.45", "length 1e-320", ("length unit",)),
    ("length 0.45", "length 1e308", ("length",)),
    ("mass 1.0", "mass nan", ("finite",)),
    ("position 0 0 0", "position 1e308 0 0", ("out of range",)),
    ("length 2.68184", "length 1e308", ("out of range",)),
    ("limits (-160.0 20.0)", "limits (nan 20)", ("'nan' is not a number",)),
    ("direction 0.692024 -0.648617 0.316857", "direction 1e300 1e300 0", ("out of range",)),
])
def test_asf_numbers_out_of_range_are_rejected_with_the_line(s07, old, new, words):
    folder, asf, _ = s07
    assert old in asf, old
    lineno = asf[:asf.index(old)].count("\n") + 1
    (folder / "07.asf").write_text(asf.replace(old, new, 1))
    rejected(read_asf, folder / "07.asf", line=lineno, words=words, path=folder / "07.asf")


def test_amc_value_out_of_range_is_rejected_with_the_line(s07, cmu):
    folder, _, lines = s07
    i = frame_lines(lines)[4] + 1
    name = lines[i].split()[0]
    lines[i] = " ".join([name, "1e300", *lines[i].split()[2:]])
    (folder / "07_01.amc").write_text("\n".join(lines) + "\n")
    skel = read_asf(folder / "07.asf")
    rejected(read_amc, folder / "07_01.amc", skel, line=i + 1, words=("out of range",))


# ---- item 8: bone names Blender can hold ----------------------------------------------------------

def test_bone_name_over_63_bytes_is_rejected_with_the_line(s07):
    folder, asf, _ = s07
    long = "b" * 62 + "\u00e9"  # 64 bytes of UTF-8, 63 characters
    lineno = asf[:asf.index("name lhipjoint")].count("\n") + 1
    (folder / "07.asf").write_bytes(asf.replace("lhipjoint", long).encode("utf-8"))
    rejected(read_asf, folder / "07.asf", line=lineno, words=("64 bytes", "63"))
    ok = "b" * 61 + "\u00e9"  # 63 bytes: allowed
    (folder / "07.asf").write_bytes(asf.replace("lhipjoint", ok).encode("utf-8"))
    assert ok in read_asf(folder / "07.asf").bone_names


# ---- item 3: only regular files, sizes checked before reading ------------------------------------

def _in_thread(call, timeout=5.0):
    """Run ``call`` in a thread; return (finished, exception) so a hang fails instead of blocking."""
    box = {}

    def run():
        try:
            call()
        except BaseException as e:  # noqa: BLE001 - handed back to the test
            box["error"] = e
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    return not t.is_alive(), box.get("error")


def test_fifo_asf_amc_and_labels_are_refused_without_blocking(s07):
    folder, _, _ = s07
    for name in ("fifo.asf", "fifo.amc", "fifo.tsv"):
        os.mkfifo(folder / name)
    skel = read_asf(folder / "07.asf")
    for call, error in ((lambda: read_asf(folder / "fifo.asf"), AcclaimError),
                        (lambda: read_amc(folder / "fifo.amc", skel), AcclaimError),
                        (lambda: read_labels(folder / "fifo.tsv"), LabelsError)):
        finished, err = _in_thread(call)
        assert finished, "reading a FIFO blocked"
        assert isinstance(err, error) and "FIFO" in str(err) and "fifo." in str(err), err
    for name in ("fifo.asf", "fifo.amc", "fifo.tsv"):  # nothing was written into them, they are still FIFOs
        assert os.path.exists(folder / name)


def test_character_device_is_refused(tmp_path):
    finished, err = _in_thread(lambda: read_asf("/dev/zero"))
    assert finished and isinstance(err, AcclaimError) and "character device" in str(err)


def test_sparse_huge_amc_is_refused_before_reading(s07):
    folder, _, _ = s07
    big = folder / "07_02.amc"
    with open(big, "wb") as f:
        f.truncate(1 << 30)  # 1 GB, sparse: reading it would take a second and 1 GB of memory
    skel = read_asf(folder / "07.asf")
    err = rejected(read_amc, big, skel, words=("1024 MB", "more than"))
    assert err.path == str(big)


def test_every_reader_error_is_in_the_family(tmp_path):
    """Missing files and folders: MotionIndexError subclasses naming the path."""
    for call in (lambda: read_asf(tmp_path / "none.asf"), lambda: read_asf(tmp_path),
                 lambda: read_labels(tmp_path / "none.tsv"), lambda: read_queries(tmp_path)):
        with pytest.raises(MotionIndexError, match=str(tmp_path)):
            call()


def _chain_asf(n, reverse=False):
    """An ASF whose ``n`` bones form one chain, listed children first when ``reverse``."""
    head = (":version 1.10\n:name chain\n:units\n mass 1.0\n length 0.45\n angle deg\n:root\n order TX TY TZ RX RY RZ\n"
            " axis XYZ\n position 0 0 0\n orientation 0 0 0\n:bonedata\n")
    order = reversed(range(n)) if reverse else range(n)
    bones = "".join(f" begin\n id {i}\n name b{i}\n direction 0 1 0\n length 1\n axis 0 0 0 XYZ\n dof rx\n end\n"
                    for i in order)
    return head + bones + ":hierarchy\n begin\n root b0\n" + "".join(f" b{i} b{i + 1}\n" for i in range(n - 1)) + " end\n"


def test_long_bone_chain_parses_in_linear_time():
    """Other cases of the same kind: ordering parents first went round every bone once per level, and
    the hierarchy walk searched a list: quadratic, 6-8 s for a 10,000-bone chain (minutes for what
    fits in 16 MB). Now linear: four times the bones take about four times as long (quadratic: 16)."""
    import time
    from motion_index.io_amc.asf import MAX_BONES, parse_asf

    def seconds(n):
        text = _chain_asf(n, reverse=True)
        best = float("inf")
        for _ in range(2):
            t0 = time.perf_counter()
            parse_asf(text, "chain.asf")
            best = min(best, time.perf_counter() - t0)
        return best
    small, large = seconds(MAX_BONES // 4), seconds(MAX_BONES)
    assert large / small < 8.0, (small, large)
    skel = parse_asf(_chain_asf(MAX_BONES, reverse=True), "chain.asf")
    assert [b.name for b in skel.bones] == [f"b{i}" for i in range(MAX_BONES)]  # parents first
    with pytest.raises(AcclaimError, match="more than 10000 bones") as info:
        parse_asf(_chain_asf(MAX_BONES + 1), "chain.asf")
    assert info.value.line is not None
