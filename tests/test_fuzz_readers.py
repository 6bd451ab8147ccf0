"""Issue 11: property-based fuzzing of the ASF, AMC, labels and queries readers with Hypothesis.

Inputs are real files mutated (lines dropped, repeated, cut; tokens replaced by hostile ones: NaN,
huge and tiny numbers, superscript digits, quotes, BOMs, Latin-1 bytes) and free text from each
format's own vocabulary. The property: a reader returns a well-formed result (finite numbers, names
Blender can hold, consecutive frames) or raises the project's error family naming the file; never
another exception, never a hang. A fixed seed (derandomize) and budget keep CI repeatable: about
two seconds per reader. Every failure found became a named regression test at the bottom.
"""

import math
import os
import tempfile
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from motion_index.indexers.library.labels import LabelsError, read_labels, read_queries  # noqa: E402
from motion_index.io_amc.amc import parse_amc  # noqa: E402
from motion_index.io_amc.asf import parse_asf  # noqa: E402
from motion_index.io_amc.errors import MotionIndexError  # noqa: E402

from motion_index_test_fuzz import edit_lines, time_limit, with_bom_or_cut  # noqa: E402  (tests/fuzz_edits.py)


settings.register_profile("motion_index", derandomize=True, max_examples=250, deadline=None, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FUZZ = settings.get_profile("motion_index")
EXAMPLE_SECONDS = 5.0  # one example taking longer is a hang
NAME_BYTES = 63  # Blender's limit for a bone name (UTF-8 bytes)
INT64 = 2**63 - 1

HOSTILE = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e-320", "1e999", "0", "-0", "99999999999999999999999",
           "\u00b2", "\u0663", "1_000", "0x10", "", " ", "\t", '"', '"]', "\\", "(", ")", "((", "#", ":", ":root",
           ":bonedata", ":hierarchy", "begin", "end", "root", "limits", "dof", "rx", "l", "\ufeff", "\u00e9",
           "\x00", "\r", "x" * 70, "\u00e9" * 40, "-", "1e6", "1000001", "3.5", "-7"]


NUMBERS = ["nan", "-nan", "inf", "-inf", "1e308", "-1e308", "1e-320", "1e999", "0", "-0", "-1", "1e6", "1e7",
           "99999999999999999999999", "\u00b2", "\u0663", "1_0", "0x1", "1e", ".", "+", "3.5"]


def _is_number(token):
    try:
        float(token.strip("()"))
        return True
    except ValueError:
        return False


@st.composite
def mutated(draw, lines, max_ops=6):
    """A real file's lines after a few hostile edits, as bytes (UTF-8, Latin-1, with or without BOM).
    Besides edits anywhere, edits aimed at numbers and at one-token lines (AMC frame numbers), so
    that those rare lines are hit in a small budget."""
    lines = list(lines)
    for _ in range(draw(st.integers(1, max_ops))):
        if not lines:
            lines = [draw(st.sampled_from(HOSTILE))]
            continue
        op = draw(st.sampled_from(["token", "number", "number", "frame", "drop", "repeat", "insert", "cut", "swap"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "token":
            tokens = lines[i].split() or [""]
            k = draw(st.integers(0, len(tokens) - 1))
            tokens[k] = draw(st.sampled_from(HOSTILE) | st.text(max_size=8))
            lines[i] = " ".join(tokens)
        elif op == "number":
            spots = [(i, k) for i, line in enumerate(lines) for k, t in enumerate(line.split()) if _is_number(t)]
            if spots:
                i, k = draw(st.sampled_from(spots))
                tokens = lines[i].split()
                tokens[k] = tokens[k].replace(tokens[k].strip("()"), draw(st.sampled_from(NUMBERS)))
                lines[i] = " ".join(tokens)
        elif op == "frame":
            heads = [i for i, line in enumerate(lines) if len(line.split()) == 1 and line.strip().isdigit()]
            if heads:
                i = draw(st.sampled_from(heads))
                n = int(lines[i])
                lines[i] = draw(st.sampled_from(NUMBERS + [str(n + 2), str(n - 1), str(n + 10**12), "0"]))
        else:
            lines = edit_lines(draw, lines, i, op, HOSTILE, max_insert=5)
    text = draw(st.sampled_from(["\n", "\r\n"])).join(lines)
    return with_bom_or_cut(draw, text.encode(draw(st.sampled_from(["utf-8", "latin-1"])), "replace"))


def quietly(call):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the Latin-1 fallback warns; that is not a failure
        with time_limit(EXAMPLE_SECONDS):
            return call()


def read_or_refused(call, path, with_line=False):
    """What a reader makes of fuzzed text: its result, or None when it refused it with the
    project's error naming ``path`` (and a line, ``with_line``): never another exception or a hang."""
    try:
        return quietly(call)
    except MotionIndexError as e:
        assert e.path == path and (e.line is not None or not with_line)
        return None


def check_skeleton(skel):
    assert math.isfinite(skel.length) and skel.length > 0 and math.isfinite(skel.mass)
    assert np.all(np.isfinite(skel.root_position)) and np.all(np.isfinite(skel.root_orientation))
    names = set()
    for b in skel.bones:
        assert b.name and len(b.name.encode("utf-8")) <= NAME_BYTES and b.name not in names
        names.add(b.name)
        assert math.isfinite(b.length) and b.length >= 0
        assert np.all(np.isfinite(b.direction)) and np.all(np.isfinite(b.axis))
        assert all(not math.isnan(v) for lim in b.limits for v in lim)
        assert b.parent == "root" or b.parent in names  # parents first
    return skel


# ---------------------------------------------------------------- ASF

@pytest.fixture(scope="module")
def asf_lines(cmu):
    return (cmu / "asfamc" / "07" / "07.asf").read_text(encoding="latin-1").splitlines()


@pytest.fixture(scope="module")
def skeleton(cmu):
    return parse_asf((cmu / "asfamc" / "07" / "07.asf").read_bytes(), "07.asf")


def test_fuzz_asf(asf_lines):
    @FUZZ
    @given(mutated(asf_lines))
    def run(data):
        skel = read_or_refused(lambda: parse_asf(data, "fuzz.asf"), "fuzz.asf")
        if skel is not None:
            check_skeleton(skel)
    run()


@FUZZ
@given(st.lists(st.sampled_from(HOSTILE + ["name", "id", "direction", "length", "axis", "XYZ", "units",
                                           "mass", "angle", "deg", "order", "position", "orientation",
                                           "\n", "\n", "\n"]), max_size=60))
def test_fuzz_asf_vocabulary(tokens):
    text = " ".join(tokens)
    skel = read_or_refused(lambda: parse_asf(text, "fuzz.asf"), "fuzz.asf")
    if skel is not None:
        check_skeleton(skel)


# ---------------------------------------------------------------- AMC

@pytest.fixture(scope="module")
def amc_lines(cmu):
    lines = (cmu / "asfamc" / "07" / "07_09.amc").read_text(encoding="latin-1").splitlines()
    heads = [i for i, s in enumerate(lines) if s.strip().isdigit()]
    return lines[:heads[12]]  # the header and 11 frames: small enough for many examples


def check_motion(motion, skeleton):
    n = motion.frame_count
    assert n > 0 and np.all(np.diff(motion.frames) == 1) and 0 <= motion.frames[0] < INT64  # no gap read as time
    for name, values in motion.channels.items():
        dof = skeleton.root_order if name == "root" else skeleton.bone(name).dof
        assert values.shape == (n, len(dof)) and np.all(np.isfinite(values))


def test_fuzz_amc(amc_lines, skeleton):
    @FUZZ
    @given(mutated(amc_lines), st.booleans())
    def run(data, keep_complete):
        motion = read_or_refused(lambda: parse_amc(data, skeleton, "fuzz.amc", keep_complete), "fuzz.amc")
        if motion is not None:
            check_motion(motion, skeleton)
    run()


@st.composite
def frame_edits(draw, lines):
    """The file with only its frame number lines edited: gaps, repeats, huge and non-ASCII digits."""
    lines = list(lines)
    heads = [i for i, line in enumerate(lines) if line.strip().isdigit()]
    for i in draw(st.lists(st.sampled_from(heads), min_size=1, max_size=3, unique=True)):
        n = int(lines[i])
        lines[i] = draw(st.sampled_from([str(n + 2), str(n - 1), str(n + 10**12), "0", f" {n} ", f"{n}\t"]
                                        + NUMBERS))
    return "\n".join(lines).encode("utf-8")


def test_fuzz_amc_frame_numbers(amc_lines, skeleton):
    @FUZZ
    @given(frame_edits(amc_lines))
    def run(data):
        motion = read_or_refused(lambda: parse_amc(data, skeleton, "fuzz.amc"), "fuzz.amc", with_line=True)
        if motion is not None:
            check_motion(motion, skeleton)
    run()


@st.composite
def number_edits(draw, lines):
    """The file with only numbers replaced by hostile ones (NaN, huge, tiny, non-ASCII digits)."""
    lines = list(lines)
    spots = [(i, k) for i, line in enumerate(lines) if not line.lstrip().startswith("#")
             for k, t in enumerate(line.split()) if _is_number(t)]
    for i, k in draw(st.lists(st.sampled_from(spots), min_size=1, max_size=3)):
        tokens = lines[i].split()
        tokens[k] = tokens[k].replace(tokens[k].strip("()"), draw(st.sampled_from(NUMBERS)))
        lines[i] = " ".join(tokens)
    return "\n".join(lines).encode("utf-8")


def test_fuzz_asf_numbers(asf_lines):
    @FUZZ
    @given(number_edits(asf_lines))
    def run(data):
        skel = read_or_refused(lambda: parse_asf(data, "fuzz.asf"), "fuzz.asf", with_line=True)
        if skel is not None:
            check_skeleton(skel)
    run()


def test_fuzz_amc_numbers(amc_lines, skeleton):
    @FUZZ
    @given(number_edits(amc_lines))
    def run(data):
        motion = read_or_refused(lambda: parse_amc(data, skeleton, "fuzz.amc"), "fuzz.amc", with_line=True)
        if motion is not None:
            check_motion(motion, skeleton)
    run()


# ---------------------------------------------------------------- labels and queries

LABEL_WORDS = ["clip", "subject", "frames", "fps", "cmu_description", "classes", "query", "start_frame",
               "end_frame", "class", "07_01", "walk", "run,jump", "1", "316", "120", "-5", "0", "nan", "1e400",
               "\u00b2", "99999999999999999999", "#", "\ufeff", "\u00e9", "caf\u00e9", '"', ""]


@st.composite
def table(draw):
    cells = st.lists(st.sampled_from(LABEL_WORDS) | st.text(max_size=6), max_size=7)
    rows = draw(st.lists(cells, max_size=8))
    if draw(st.booleans()):  # mostly a real header, so rows are read too
        header = draw(st.sampled_from([["clip", "subject", "frames", "fps", "cmu_description", "classes"],
                                       ["query", "clip", "start_frame", "end_frame", "class"]]))
        rows.insert(0, header)
    text = draw(st.sampled_from(["\n", "\r\n", "\r"])).join("\t".join(r) for r in rows)
    data = text.encode(draw(st.sampled_from(["utf-8", "latin-1"])), "replace")
    if draw(st.booleans()):
        data = b"\xef\xbb\xbf" + data
    return data


@pytest.mark.parametrize("reader", [read_labels, read_queries])
def test_fuzz_tables(reader):
    folder = tempfile.mkdtemp(prefix="mi-fuzz-")
    path = os.path.join(folder, "table.tsv")

    @FUZZ
    @given(table())
    def run(data):
        with open(path, "wb") as f:
            f.write(data)
        try:
            result = quietly(lambda: reader(path))
        except LabelsError as e:
            assert e.path == path
            return
        if reader is read_queries:
            assert result and all(1 <= q.start <= q.end for q in result)
        else:
            assert all(label.clip for label in result.values())
    try:
        run()
    finally:
        os.unlink(path) if os.path.exists(path) else None
        os.rmdir(folder)


# ---------------------------------------------------------------- failures the fuzzing found

@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e999"])
def test_regression_asf_bone_id_not_finite(asf_lines, value):
    """Found by test_fuzz_asf_numbers: ``id inf`` raised OverflowError (int(float('inf')))."""
    text = "\n".join(asf_lines).replace("id 19", f"id {value}", 1)
    line = text[:text.index(f"id {value}")].count("\n") + 1
    with pytest.raises(MotionIndexError, match="bone id must be a whole number") as info:
        parse_asf(text, "fuzz.asf")
    assert info.value.line == line
