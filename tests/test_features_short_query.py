"""One-frame queries of the relational-features technique against a brute-force search over every
frame of a small real library: a single pose is one feature code, a segment of length 1."""

import numpy as np
import pytest

from motion_index.indexers.base import Query
from motion_index.indexers.entries import Entry
from motion_index.indexers.motion_data import MotionData, motion_data
from motion_index.indexers.registry import technique
from motion_index.indexers.relational import feature_sets as R
from motion_index.io_amc.clip import load_clip
from motion_index.io_amc.errors import ParameterError

CLIPS = ["35_02", "07_01", "60_01", "01_02", "131_07"]   # walk, walk, salsa, climb, jump
CONFIGS = [("thesis19", False), ("mueller39", True), ("mueller39", False)]


@pytest.fixture(scope="module")
def toy(amc_path):
    clips = {c: load_clip(str(amc_path(c))) for c in CLIPS}
    return clips, {c: motion_data(clip) for c, clip in clips.items()}


def rows(d, r, n=1):
    """Rows r..r+n-1 of ``d`` as a motion of their own."""
    s = slice(r, r + n)
    return MotionData(d.joint_names, d.positions[s], d.world[s], d.local[s], d.fps, d.frame_map[s],
                      d.rest_offsets, "query")


def bits(x):
    return bin(int(x)).count("1")


def known_mask(d, r, set_name, hysteresis):
    """The features a lone pose decides, found from row r of the whole clip: not a velocity, and
    with hysteresis not between the off and on thresholds (the band where the past decides)."""
    q = R.quantities(d, set_name)[r]
    mask = 0
    for i, f in enumerate(R.feature_set(set_name)):
        s = 1.0 if f.op == ">" else -1.0
        band = hysteresis and f.off != f.on and s * f.off < s * q[i] <= s * f.on
        if f.name not in R.VELOCITY_FEATURES[set_name] and not band:
            mask |= 1 << i
    return mask


def test_velocity_features_are_those_a_single_pose_cannot_measure(toy):
    """A feature's quantity on one pose equals its value at that frame of the clip exactly when it
    measures no velocity: the list the one-frame mask leaves out is the right one."""
    d = toy[1]["60_01"]
    for set_name in R.FEATURE_SETS:
        whole = R.quantities(d, set_name)
        differs = set()
        for r in range(10, len(whole) - 10, 25):
            one = R.quantities(rows(d, r), set_name)[0]
            differs |= {f.name for f, a, b in zip(R.feature_set(set_name), one, whole[r]) if not np.isclose(a, b)}
        assert differs == set(R.VELOCITY_FEATURES[set_name]), set_name


@pytest.mark.parametrize("set_name, hysteresis", CONFIGS)
def test_one_frame_query_against_brute_force_over_every_frame(toy, set_name, hysteresis):
    """For a pose taken from a clip: every clip scores the fewest differing decided bits of any
    of its frames (over the decided bits); the clip itself and every clip holding that code score
    0 and come first, located on such a frame; exact mode counts the runs of such frames; the pruned
    top 2 equals the full ranking's."""
    clips, datas = toy
    rng = np.random.default_rng(4)
    for mode in ("ranked", "exact"):
        t = technique("features", feature_set=set_name, hysteresis=hysteresis, mode=mode)
        entries = [Entry(c, "", t.features(datas[c]), datas[c].frame_map, clips[c].frame_count) for c in CLIPS]
        codes = {e.clip: e.features["codes"].astype(np.uint64) for e in entries}
        for _ in range(8):
            own = CLIPS[int(rng.integers(len(CLIPS)))]
            d = datas[own]
            r = int(rng.integers(20, len(d.positions) - 20))
            mask = np.uint64(known_mask(d, r, set_name, hysteresis))
            want = codes[own][r] & mask    # the clip's own code at that frame, on the decided bits
            ranking = t.search(Query(rows(d, r)), entries, top=None)
            got = {m.clip: m for m in ranking}
            holds = {c: (codes[c] & mask) == want for c in CLIPS}
            assert holds[own][r]
            if mode == "ranked":
                for c in CLIPS:
                    diff = min(bits(x) for x in (codes[c] ^ want) & mask)
                    assert got[c].score == diff / bits(mask), (own, r, c)
                assert got[own].score == 0 and ranking[0].score == 0
                for c in CLIPS:
                    if holds[c].any():   # located on a frame that holds the pose's code
                        fm = datas[c].frame_map
                        inside = (fm >= got[c].start) & (fm <= got[c].end)
                        assert holds[c][inside].any(), (own, r, c)
                top = t.search(Query(rows(d, r)), entries, top=2)
                assert [(m.clip, m.score) for m in top] == [(m.clip, m.score) for m in ranking[:2]]
            else:
                for c in CLIPS:
                    h = holds[c].astype(int)
                    runs = int(h[0] + np.sum(np.diff(h) == 1))
                    assert got[c].score == 1.0 / (1 + runs) and got[c].match == (runs > 0), (own, r, c)


def test_a_query_of_a_few_file_frames_is_one_pose(toy, amc_path):
    """Frames 401-403 of a 120 frames/s file are one row at the index rate: its own clip holds the
    pose, so it scores 0 and comes first (its still velocities made it miss before)."""
    clips, datas = toy
    t = technique("features", feature_set="mueller39")
    entries = [Entry(c, "", t.features(datas[c]), datas[c].frame_map, clips[c].frame_count) for c in CLIPS]
    for start, end in ((401, 401), (401, 403)):
        q = Query(motion_data(clips["60_01"], start=start, end=end), "", start, end)
        assert len(q.data.positions) == 1
        best = t.search(q, entries, top=None)
        own = [m for m in best if m.clip == "60_01"][0]
        assert own.score == 0 == best[0].score


def test_a_one_frame_query_of_velocities_only_is_refused(toy):
    clips, datas = toy
    t = technique("features", feature_set="mueller39", care=["root_fast", "lhand_fast"])
    entries = [Entry(c, "", t.features(datas[c]), datas[c].frame_map, clips[c].frame_count) for c in CLIPS]
    d = datas["35_02"]
    with pytest.raises(ParameterError, match=r"one frame has no velocity.*at least 2 frames at 30 frames/s"):
        t.search(Query(rows(d, 50)), entries)
    assert len(t.search(Query(rows(d, 50, 2)), entries, top=None)) == len(CLIPS)   # two frames: a velocity
