"""dtw_3d's order-free pose-set score (indexers/dtw/pose_sets.py) against the Chamfer distance
written out from its definition: frame against frame with the textbook point cloud distance, on
real clips; the search's scores against the two-way score plus the weighted, standardised
pose-set cost computed here in float64."""

import hashlib

import numpy as np
import pytest

from motion_index.indexers import Query, technique
from motion_index.indexers.dtw import local_costs as lc
from motion_index.indexers.dtw import pose_sets as PS
from motion_index.indexers.dtw.dtw_3d import cloud_distance_f64
from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc.clip import load_clip
from motion_index.io_amc.errors import ParameterError

LIBRARY = ["35_01", "16_15", "05_04", "09_06", "60_01", "131_07", "07_01"]


def chamfer(ca, cb, w, distance):
    """Mean over a's frames of the nearest of b's, plus the same the other way, by loops."""
    D = distance(ca, cb, w)
    forward = np.mean([min(D[i, j] for j in range(len(cb))) for i in range(len(ca))])
    backward = np.mean([min(D[i, j] for i in range(len(ca))) for j in range(len(cb))])
    return forward + backward


@pytest.fixture(scope="module")
def library(amc_path):
    tech = technique("dtw_3d", hub=0.0, poses=0.0)
    entries = entries_from_paths(tech, [amc_path(n) for n in LIBRARY])
    names = [str(s) for s in entries[0].features["joint_names"]]
    idx = [names.index(j) for j in tech.default_joints]
    return tech, entries, idx


def test_pose_rows_take_about_7_5_frames_a_second():
    assert list(PS.pose_rows(10, 30)) == [0, 4, 8]
    assert list(PS.pose_rows(5, 120)) == [0]
    assert list(PS.pose_rows(3, 5)) == [0, 1, 2]     # a slow clip keeps every frame


def test_set_cost_is_the_chamfer_distance_of_the_textbook_cloud_distance(library):
    tech, entries, idx = library
    w = np.full(len(idx), 1.0 / len(idx))
    a = entries[0].features["positions"][::9][:, idx]
    b = entries[2].features["positions"][::13][:, idx]
    ca, cb = (lc.window_clouds(np.asarray(p, np.float64), 0, 1) for p in (a, b))
    want = chamfer(ca, cb, w, lc.cloud_distance_plain)      # pair by pair, optimal_alignment
    sides = [tech.cost_side({"positions": p}, slice(None), w) for p in (a, b)]
    assert PS.set_cost(tech, *sides) == pytest.approx(want, abs=1e-4)     # float32 operands
    assert PS.set_cost(tech, *sides) == pytest.approx(PS.set_cost(tech, *sides[::-1]), abs=1e-4)
    assert PS.set_cost(tech, sides[0], sides[0]) == pytest.approx(0.0, abs=1e-3)


def reference_poses(tech, entries, idx, qpos, fps, own=None):
    """Every clip's pose-set cost for query positions ``qpos`` (frames, default joints) in
    standard deviations of the query's costs over the first 16 clips in hash order (here all
    of them, the query's own clip left out), each from float64 clouds 4 frames apart."""
    w = np.full(len(idx), 1.0 / len(idx))
    clouds = lambda pos: lc.window_clouds(np.asarray(pos, np.float64)[::4], 0, 1)
    q = clouds(qpos)
    cost = {e.clip: chamfer(q, clouds(e.features["positions"][:, idx]), w, cloud_distance_f64) for e in entries}
    order = sorted(entries, key=lambda e: hashlib.sha1(e.clip.encode()).hexdigest())[:16]
    ref = np.array([cost[e.clip] for e in order if e.clip != own])
    return {c: (v - ref.mean()) / ref.std() for c, v in cost.items()}


@pytest.mark.parametrize("query,own", [(("60_02", 1, 1500), None),     # not in the library
                                       (("131_07", 1, 600), "131_07")])  # a library clip's start
def test_search_adds_the_weighted_standardised_pose_set_cost(library, amc_path, query, own):
    tech, entries, idx = library
    clip, start, end = query
    qd = motion_data(load_clip(amc_path(clip)), 30, start, end)
    q = Query(qd, clip=own)
    qpos = tech.features(qd)["positions"][:, [list(qd.joint_names).index(j) for j in tech.default_joints]]
    poses = reference_poses(tech, entries, idx, qpos, 30, own)
    plain = {m.clip: m for m in tech.search(q, entries, top=None)}
    for b in (1.0, 2.5):
        got = technique("dtw_3d", hub=0.0, poses=b).search(q, entries, top=None)
        assert sorted(m.clip for m in got) == sorted(LIBRARY)
        for m in got:
            assert m.score == pytest.approx(plain[m.clip].score + b * poses[m.clip], rel=1e-3, abs=5e-3)
            # where it matched and whether it is a match stay the forward search's
            assert (m.start, m.end, m.match) == (plain[m.clip].start, plain[m.clip].end, plain[m.clip].match)
        assert [m.score for m in got] == sorted(m.score for m in got)
        fast = technique("dtw_3d", hub=0.0, poses=b).search(q, entries, top=3)
        assert [m.clip for m in fast] == [m.clip for m in got[:3]]


def test_pose_weight_from_0_to_4_changes_only_the_search():
    for bad in (-0.1, 4.5, True, "1"):
        with pytest.raises(ParameterError, match="poses"):
            technique("dtw_3d", poses=bad)
    assert technique("dtw_3d", poses=2.0).cache_key() == technique("dtw_3d", poses=0.0).cache_key()
    with pytest.raises(ParameterError):
        technique("dtw_quat", poses=1.0)       # dtw_3d's parameter only
