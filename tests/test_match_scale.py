"""dtw_3d's spread-scaled match threshold (``match_scale``): the spread against a double loop,
what it does not depend on, and every search's decisions against the rule written out by hand
on real clips (the fast path, the complete ranking, and ``match_scale=0``)."""

import numpy as np
import pytest

from motion_index.indexers import Query, technique
from motion_index.indexers.dtw import dtw_3d as D
from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.motion_data import motion_data
from motion_index.indexers.proportions import limb_positions
from motion_index.io_amc.clip import load_clip
from motion_index.io_amc.errors import ParameterError

LIBRARY = ["35_01", "16_15", "05_04", "60_01", "131_07", "07_01"]


def spread_by_loops(p):
    """Root mean square distance of each joint, relative to joint 0, from its mean place."""
    n, k, _ = p.shape
    mean = [[sum(p[t, j, a] - p[t, 0, a] for t in range(n)) / n for a in range(3)] for j in range(k)]
    total = 0.0
    for t in range(n):
        for j in range(k):
            total += sum((p[t, j, a] - p[t, 0, a] - mean[j][a]) ** 2 for a in range(3))
    return (total / (n * k)) ** 0.5


def test_spread_equals_the_double_loop_and_ignores_where_the_actor_is():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(40, 6, 3))
    assert D.pose_spread(p) == pytest.approx(spread_by_loops(p), rel=1e-12)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = p @ R.T + rng.normal(size=(40, 1, 3))      # turned once, shifted in every frame
    assert D.pose_spread(moved) == pytest.approx(D.pose_spread(p), rel=1e-12)
    still = np.repeat(p[:1], 30, axis=0)
    assert D.pose_spread(still) == pytest.approx(0.0, abs=1e-12)
    assert D.pose_spread(np.zeros((0, 6, 3))) == 0.0


@pytest.fixture(scope="module")
def library(amc_path):
    tech = technique("dtw_3d")
    return tech, entries_from_paths(tech, [amc_path(n) for n in LIBRARY])


def hand_spread(tech, q):
    """The searched part's cloud joints at canonical limb lengths, by the double loop."""
    data = tech.active_part(q).data
    names = list(data.joint_names)
    p = limb_positions(data)[:, [names.index(j) for j in D.CLOUD_JOINTS]]
    return spread_by_loops(p)


@pytest.mark.parametrize("clip,start,end", [("35_02", 1, 200),       # a walk
                                            ("60_02", 1, 1500),      # longer than its active part
                                            ("16_15", 1, 240)])      # not a library clip's twin
def test_decisions_follow_the_scaled_threshold(library, amc_path, clip, start, end):
    tech, entries = library
    q = Query(motion_data(load_clip(amc_path(clip)), 30, start, end))
    s = hand_spread(tech, q)
    assert tech.query_pose_spread(q) == pytest.approx(s, rel=1e-9)
    limit = tech.threshold * (max(s, D.SPREAD_FLOOR) / D.SPREAD_REFERENCE) ** 0.5
    prepared = tech.prepare(entries)
    for top in (None, 3):
        got = tech.search(q, prepared, top=top)
        assert got
        # the two-way score ranks; decisions are on the forward cost, which the plain search gives
        forward = {m.clip: m.score for m in tech._forward_plain(tech.active_part(q), entries, None, None)}
        for m in got:
            assert m.match == (forward[m.clip] <= limit)
    one = technique("dtw_3d", two_way=0)
    flat = technique("dtw_3d", two_way=0, match_scale=0)
    assert flat.threshold == D.DTW3D.LIMBS_THRESHOLDS[("local", "motion", False, 1)]
    for m, f in zip(one.search(q, entries, top=None), flat.search(q, entries, top=None)):
        assert (m.clip, m.score) == (f.clip, f.score)       # the ranking is the same
        assert m.match == (m.score <= limit)
        assert f.match == (f.score <= flat.threshold)
    if clip == "60_02":  # salsa: its other salsa clip is a match only on the scaled threshold
        pair = {m.clip: (m.match, f.match) for m, f in zip(one.search(q, entries, top=None),
                                                           flat.search(q, entries, top=None))}
        assert pair["60_01"] == (True, False)


def test_a_query_that_moves_more_gets_a_larger_threshold(amc_path):
    tech = technique("dtw_3d")
    walk = Query(motion_data(load_clip(amc_path("35_02")), 30, 1, 200))
    standing = Query(motion_data(load_clip(amc_path("35_02")), 30, 1, 1))   # one frame: no spread
    idx = tech.joint_indices_for(list(walk.data.joint_names), None)
    assert tech.query_pose_spread(standing) == 0.0
    assert tech.match_limit(standing.data, idx) == pytest.approx(
        tech.threshold * (D.SPREAD_FLOOR / D.SPREAD_REFERENCE) ** 0.5)
    assert tech.match_limit(walk.data, idx) > tech.match_limit(standing.data, idx)


@pytest.mark.parametrize("bad", [-0.5, 3.0, "high", True])
def test_match_scale_must_be_a_small_number(bad):
    with pytest.raises(ParameterError, match="match_scale"):
        technique("dtw_3d", match_scale=bad)


def test_match_scale_does_not_change_the_stored_features():
    assert technique("dtw_3d", match_scale=0).cache_key() == technique("dtw_3d").cache_key()
