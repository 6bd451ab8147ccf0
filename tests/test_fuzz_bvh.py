"""Property-based fuzzing of the BVH reader and the canonical mapping with Hypothesis.

Inputs are real BVH files (cgspeed's Daz-style 09_06 and a Bandai Namco clip, cut to 30 frames)
mutated: lines dropped, repeated, swapped or cut, tokens replaced by hostile ones (NaN, huge
numbers, braces, keywords, non-ASCII), CR or CRLF ends, a BOM, a cut inside a line. The property:
``parse_bvh`` followed by ``canonical_motion`` returns finite arrays, or raises the project's error
family naming the file; never another exception, never a hang. A fixed seed keeps CI repeatable.
"""

import os
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from motion_index.io_amc.bvh import parse_bvh  # noqa: E402
from motion_index.io_amc.bvh_canonical import canonical_motion  # noqa: E402
from motion_index.io_amc.errors import FileWarning, MotionIndexError  # noqa: E402

from motion_index_test_fuzz import edit_lines, time_limit, with_bom_or_cut  # noqa: E402  (tests/fuzz_edits.py)

DATA = os.environ.get("MOTION_INDEX_DATA") or os.path.join(os.path.dirname(__file__), "..", "..", "shared", "cmu")
FILES = [os.path.join(DATA, "bvh", "09_06.bvh"),
         os.path.join(DATA, "bvh-other", "bandai2", "dataset-2_walk_active_018.bvh")]
pytestmark = pytest.mark.skipif(not all(os.path.isfile(f) for f in FILES),
                                reason=f"real BVH files not found under {DATA} (set MOTION_INDEX_DATA)")

HOSTILE = ["nan", "-inf", "1e308", "1e999", "0", "-0", "1e-320", "{", "}", "ROOT", "JOINT", "End", "Site",
           "OFFSET", "CHANNELS", "MOTION", "Frames:", "Frame", "Time:", "Xrotation", "Qrotation", "6", "-1",
           "3", "99999999999", "\u00e9", "\ufeff", "\x00", "", "x" * 70, "1_0", "0x1"]
FUZZ = settings(derandomize=True, max_examples=200, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _lines(path, frames=30):
    text = open(path, encoding="utf-8").read().splitlines()
    head = next(i for i, line in enumerate(text) if line.startswith("Frame Time"))
    text[head - 1] = f"Frames: {frames}"
    return text[:head + 1 + frames]


SOURCES = [_lines(f) for f in FILES] if all(os.path.isfile(f) for f in FILES) else [["HIERARCHY"]]


@st.composite
def mutated(draw):
    lines = list(draw(st.sampled_from(SOURCES)))
    for _ in range(draw(st.integers(1, 5))):
        if not lines:
            lines = [draw(st.sampled_from(HOSTILE))]
            continue
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["token", "token", "drop", "repeat", "insert", "cut", "swap"]))
        if op == "token":
            tokens = lines[i].split() or [""]
            tokens[draw(st.integers(0, len(tokens) - 1))] = draw(st.sampled_from(HOSTILE))
            lines[i] = " ".join(tokens)
        else:
            lines = edit_lines(draw, lines, i, op, HOSTILE, max_insert=4)
    return with_bom_or_cut(draw, draw(st.sampled_from(["\n", "\r\n", "\r"])).join(lines).encode("utf-8", "replace"))


@FUZZ
@given(mutated())
def test_bvh_reader_and_mapping_never_crash(data):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        warnings.simplefilter("error", RuntimeWarning)  # an overflow inside numpy is a failure too
        try:
            with time_limit():
                canon = canonical_motion(parse_bvh(data, "fuzz.bvh"))
        except MotionIndexError as e:
            assert e.path == "fuzz.bvh" and e.reason
            return
    # a reader's doubt (a Frames count other than the data lines) is ours and names the file
    assert all(issubclass(w.category, FileWarning) and "fuzz.bvh" in str(w.message) for w in seen), \
        [str(w.message) for w in seen]
    for arr in (canon.positions, canon.world, canon.local, canon.rest_offsets):
        assert np.all(np.isfinite(arr))
    assert len(canon.frame_map) == len(canon.positions) >= 1
