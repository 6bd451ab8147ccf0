"""Canonical proportions (indexers/proportions.py) against what they promise, on real clips of
differently sized CMU subjects: every bone gets the canonical body's length, keeps its direction in
every frame, and two subjects' canonical skeletons have the same bone lengths."""

import numpy as np
import pytest

from motion_index.indexers.motion_data import motion_data
from motion_index.indexers.proportions import (REFERENCE_LEG, body_scale, canonical_lengths,
                                               canonical_positions)
from motion_index.io_amc import load_clip
from motion_index.io_amc.canonical import REST


def bones(pos, parents):
    """(F, J-1, 3) bone vectors (end minus parent's end) of every non-root joint."""
    j = np.arange(1, len(parents))
    return pos[:, j] - pos[:, np.asarray(parents)[j]]


@pytest.fixture(scope="module")
def clips(amc_path):
    return [motion_data(load_clip(amc_path(c)), 30, 1, 200) for c in ("07_01", "35_01", "131_03")]


def test_bones_get_the_canonical_lengths_and_keep_their_directions(clips):
    for data in clips:
        out = canonical_positions(data)
        assert out.shape == data.positions.shape
        got, before = bones(out, data.parents), bones(np.asarray(data.positions, float), data.parents)
        want = canonical_lengths(data.joint_names)[1:]
        own = np.linalg.norm(data.rest_offsets, axis=1)[1:]
        moving = own > 1e-9
        # lengths: the canonical body's (CMU units of REST times 1/0.45 inch), every frame
        assert np.allclose(np.linalg.norm(got, axis=2)[:, moving], want[moving], atol=1e-9)
        # directions: unchanged (cosine 1) in every frame
        cos = np.einsum("fjd,fjd->fj", got[:, moving], before[:, moving]) / (
            np.linalg.norm(got[:, moving], axis=2) * np.linalg.norm(before[:, moving], axis=2))
        assert np.allclose(cos, 1.0, atol=1e-9)
        # the root path: scaled by the legs' factor
        assert np.allclose(out[:, 0], np.asarray(data.positions)[:, 0] * body_scale(data))


def test_subjects_of_different_size_end_up_on_one_skeleton(clips):
    lengths = [np.linalg.norm(bones(canonical_positions(d), d.parents), axis=2)[0] for d in clips]
    raw = [np.linalg.norm(bones(np.asarray(d.positions, float), d.parents), axis=2)[0] for d in clips]
    assert not np.allclose(raw[0], raw[1], atol=1e-3)      # the subjects do differ
    for a in lengths[1:]:
        assert np.allclose(a, lengths[0], atol=1e-9)


def test_canonical_lengths_are_the_rest_table_in_meters():
    got = canonical_lengths(["lfemur", "ltibia", "nonsense"])
    assert got[0] == pytest.approx(REST["lfemur"][2] * 0.0254 / 0.45)
    assert got[1] == pytest.approx(REST["ltibia"][2] * 0.0254 / 0.45)
    assert np.isnan(got[2])
    # the canonical legs are near the body_scale reference (the two measures agree on the body)
    assert got[0] + got[1] == pytest.approx(REFERENCE_LEG, rel=0.06)


def test_without_a_hierarchy_only_the_size_is_taken_out(clips):
    from dataclasses import replace
    data = replace(clips[0], parents=None)
    assert np.allclose(canonical_positions(data), np.asarray(data.positions) * body_scale(data))


def test_limb_chains_get_canonical_lengths_and_the_rest_the_size_factor(clips):
    from motion_index.indexers.proportions import LIMB_CHAINS, limb_positions
    for data in clips:
        out = limb_positions(data)
        names = list(data.joint_names)
        got = np.linalg.norm(bones(out, data.parents), axis=2)       # (F, J-1)
        raw = np.linalg.norm(bones(np.asarray(data.positions, float), data.parents), axis=2)
        target = canonical_lengths(names)
        in_chain = set()
        for chain in LIMB_CHAINS:
            ix = [names.index(n) for n in chain]
            in_chain.update(ix)
            assert np.allclose(got[:, [i - 1 for i in ix]].sum(axis=1), target[ix].sum(), atol=1e-9)
            # one factor per chain: the chain's bones keep their ratio
            if len(ix) == 2:
                assert np.allclose(got[:, ix[0] - 1] / got[:, ix[1] - 1], raw[:, ix[0] - 1] / raw[:, ix[1] - 1])
        rest = [j for j in range(1, len(names)) if j not in in_chain and raw[0, j - 1] > 1e-9]
        assert np.allclose(got[:, [j - 1 for j in rest]], raw[:, [j - 1 for j in rest]] * body_scale(data))


def test_heights_are_measured_from_the_clips_floor(clips):
    from motion_index.indexers.proportions import FOOT_JOINTS, above_floor
    data = clips[1]
    names = list(data.joint_names)
    p = np.asarray(data.positions, float)
    feet = [names.index(n) for n in FOOT_JOINTS]
    out = above_floor(p, names)
    assert np.percentile(out[:, feet, 2].min(axis=1), 5) == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(out[..., :2], p[..., :2])                     # the ground plane is untouched
    # a raised platform (another lab's origin) changes nothing
    raised = p + np.array([0.4, -1.0, 0.48])
    assert np.allclose(above_floor(raised, names)[..., 2], out[..., 2])
    # a jump in 3 of the frames does not move the floor (a robust minimum)
    jump = p.copy()
    jump[10:13] += np.array([0.0, 0.0, 0.5])
    assert np.allclose(above_floor(jump, names)[20:], out[20:])
    # no foot joints: unchanged
    assert np.allclose(above_floor(p[:, :1], ["root"]), p[:, :1])


def loop_ground(low, h, m):
    """The ground under the actor written out frame by frame: the minimum of the lowest foot's
    height over frames i-h..i+h, the maximum of that over i-h..i+h, its mean over i-m..i+m, with
    frames beyond the ends counting as the end frame."""
    n = len(low)

    def at(x, j):
        return x[min(max(j, 0), n - 1)]
    lowest = [min(at(low, j) for j in range(i - h, i + h + 1)) for i in range(n)]
    opened = [max(at(lowest, j) for j in range(i - h, i + h + 1)) for i in range(n)]
    return np.array([sum(at(opened, j) for j in range(i - m, i + m + 1)) / (2 * m + 1) for i in range(n)])


def test_the_ground_under_the_actor_against_a_frame_by_frame_loop(clips):
    from motion_index.indexers.proportions import FOOT_JOINTS, ground_heights
    for data in clips:
        names = list(data.joint_names)
        p = np.asarray(data.positions, float)
        low = p[:, [names.index(n) for n in FOOT_JOINTS], 2].min(axis=1)
        for seconds, ramp in ((0.5, 0.25), (0.2, 0.0), (0.0, 0.1), (0.0, 0.0)):
            want = loop_ground(list(low), int(round(seconds * 30)), int(round(ramp * 30)))
            assert np.allclose(ground_heights(p, names, 30.0, seconds, ramp), want, atol=1e-12)
    assert ground_heights(p[:, :1], ["root"], 30.0) is None


def test_heights_above_the_ground_under_the_actor():
    from motion_index.indexers.proportions import FOOT_JOINTS, above_ground
    names = ["root", *FOOT_JOINTS]
    n, fps = 300, 30.0
    t = np.arange(n) / fps
    p = np.zeros((n, len(names), 3))
    p[:, 0] = np.c_[1.2 * t, np.zeros(n), np.full(n, 0.95)]               # a root walking along x
    step = 0.5 * (1 + np.sign(np.sin(2 * np.pi * t)))                      # feet down in turn
    p[:, 1:, 0] = p[:, :1, 0]
    p[:, [1, 3], 2] = 0.05 + 0.1 * step[:, None]                            # left foot and toes
    p[:, [2, 4], 2] = 0.05 + 0.1 * (1 - step)[:, None]                      # right foot and toes
    flat = above_ground(p, names, fps)
    assert np.allclose(flat[..., :2], p[..., :2]) and np.allclose(flat[..., 2], p[..., 2] - 0.05)
    # the same walk on a platform 0.3 m up: the same heights
    assert np.allclose(above_ground(p + [0.0, 0.0, 0.3], names, fps), flat)
    # up a 0.2 m step at 5 s: level walking up to 0.25 s either side of it, a ramp of the ground there
    up = p.copy()
    up[150:, :, 2] += 0.2
    got = above_ground(up, names, fps)
    assert np.allclose(got[:142], flat[:142]) and np.allclose(got[158:], flat[158:])   # +-8 frames
    assert np.all(np.abs(got[142:158, :, 2] - flat[142:158, :, 2]) <= 0.1 + 1e-12)
    # a jump of 0.4 s keeps its flight: the ground under it does not rise
    jump = p.copy()
    jump[100:112, :, 2] += 0.5
    got = above_ground(jump, names, fps)
    assert np.allclose(got[100:112, :, 2], flat[100:112, :, 2] + 0.5) and np.allclose(got[:100], flat[:100])
