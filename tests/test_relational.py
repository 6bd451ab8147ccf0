"""Relational features against textbook computations on constructed poses and symmetry on real data."""

import math

import numpy as np
import pytest

from motion_index.indexers.relational import feature_sets as R
from motion_index.indexers.motion_data import MotionData, motion_data
from motion_index.io_amc.clip import load_clip

# A standing CMU-like body facing -y, its left side at +x, z up (meters); joints are bone ends.
STAND = {
    "root": (0, 0, 1.0),
    "lhipjoint": (0.1, 0, 0.95), "lfemur": (0.1, 0, 0.5), "ltibia": (0.1, 0, 0.08),
    "lfoot": (0.1, -0.12, 0.02), "ltoes": (0.1, -0.18, 0.02),
    "rhipjoint": (-0.1, 0, 0.95), "rfemur": (-0.1, 0, 0.5), "rtibia": (-0.1, 0, 0.08),
    "rfoot": (-0.1, -0.12, 0.02), "rtoes": (-0.1, -0.18, 0.02),
    "lowerback": (0, 0, 1.1), "upperback": (0, 0, 1.2), "thorax": (0, 0, 1.35),
    "lowerneck": (0, 0, 1.45), "upperneck": (0, 0, 1.55), "head": (0, 0, 1.65),
    "lclavicle": (0.2, 0, 1.4), "lhumerus": (0.2, 0, 1.1), "lradius": (0.2, 0, 0.85),
    "lwrist": (0.2, 0, 0.77), "lhand": (0.2, 0, 0.75), "lfingers": (0.2, 0, 0.7), "lthumb": (0.2, -0.02, 0.74),
    "rclavicle": (-0.2, 0, 1.4), "rhumerus": (-0.2, 0, 1.1), "rradius": (-0.2, 0, 0.85),
    "rwrist": (-0.2, 0, 0.77), "rhand": (-0.2, 0, 0.75), "rfingers": (-0.2, 0, 0.7), "rthumb": (-0.2, -0.02, 0.74),
}
PARENT = {"lhipjoint": "root", "lfemur": "lhipjoint", "ltibia": "lfemur", "lfoot": "ltibia", "ltoes": "lfoot",
          "lowerback": "root", "upperback": "lowerback", "thorax": "upperback", "lowerneck": "thorax",
          "upperneck": "lowerneck", "head": "upperneck", "lclavicle": "thorax", "lhumerus": "lclavicle",
          "lradius": "lhumerus", "lwrist": "lradius", "lhand": "lwrist", "lfingers": "lhand", "lthumb": "lwrist"}
PARENT.update({"r" + k[1:]: ("r" + v[1:] if v.startswith("l") else v) for k, v in PARENT.items() if k.startswith("l")})
NAMES = list(STAND)
HL = 0.3  # humerus length of STAND


def body(frames):
    """MotionData from a list of {joint: position} overrides of STAND (one dict a frame)."""
    pos = np.array([[f.get(n, STAND[n]) for n in NAMES] for f in frames], dtype=float)
    rest = np.array([np.subtract(STAND[n], STAND[PARENT[n]]) if n in PARENT else (0, 0, 0) for n in NAMES])
    n = len(frames)
    return MotionData(NAMES, pos, np.zeros((n, len(NAMES), 4)), np.zeros((n, len(NAMES), 4)), 30.0,
                      np.arange(1, n + 1), rest, "constructed")


def bits_of(data, set_name, name, hysteresis=True):
    names = [f.name for f in R.feature_set(set_name)]
    return R.compute(data, set_name, hysteresis)[:, names.index(name)]


def test_body_measures_of_constructed_skeleton():
    m = R.body_measures(body([{}]))
    assert m["hl"] == pytest.approx(HL)
    assert m["sw"] == pytest.approx(0.4)
    assert m["hw"] == pytest.approx(0.2)


def test_standing_pose_is_neutral():
    """Zero means neutral (thesis 3.1.2): standing still, nothing is bent, raised, fast or low."""
    d = body([{}] * 5)
    for set_name in R.FEATURE_SETS:
        names = [f.name for f in R.feature_set(set_name)]
        on = {n for n, b in zip(names, R.compute(d, set_name)[2]) if b}
        assert on <= {"rleg_ahead", "lleg_ahead"}, (set_name, on)  # toes lie ahead of the leg plane


@pytest.mark.parametrize("set_name", ["thesis19", "mueller39"])
def test_hand_above_neck_flips_only_that_hand(set_name):
    neck_z = STAND["lowerneck"][2]
    heights = [0.8, neck_z + 0.1 * HL, neck_z + 0.3 * HL, neck_z + 0.6 * HL, 0.8]
    frames = [{"rwrist": (-0.2, -0.1, z)} for z in heights]
    got = bits_of(body(frames), set_name, "rhand_above_neck", hysteresis=False)
    expected = [1 if z - neck_z > 0.2 * HL else 0 for z in heights]  # spine vertical: neck plane is z = neck
    assert list(got) == expected == [0, 0, 1, 1, 0]
    assert not bits_of(body(frames), set_name, "lhand_above_neck").any()


def _arm_at(elbow_angle_deg):
    """Right forearm turned forward about the elbow by 180 - angle (upper arm hanging down)."""
    e = np.array(STAND["rhumerus"])
    a = math.radians(180 - elbow_angle_deg)
    d = np.array([0, -math.sin(a), -math.cos(a)])
    return {"rradius": tuple(e + 0.25 * d), "rwrist": tuple(e + 0.33 * d), "rhand": tuple(e + 0.35 * d)}


def test_elbow_at_90_degrees_is_bent_and_straight_is_not():
    angles = [180, 90, 100, 115, 180]
    d = body([_arm_at(a) for a in angles])
    assert list(bits_of(d, "thesis19", "relbow_bent")) == [0, 1, 1, 0, 0]
    assert not bits_of(d, "thesis19", "lelbow_bent").any()


def test_elbow_hysteresis_keeps_state_between_on_and_off():
    angles = [180, 115, 105, 115, 118, 125, 115, 105]
    d = body([_arm_at(a) for a in angles])
    with_h = bits_of(d, "mueller39", "relbow_bent", hysteresis=True)
    without = bits_of(d, "mueller39", "relbow_bent", hysteresis=False)
    assert list(with_h) == [0, 0, 1, 1, 1, 0, 0, 1]   # on below 110, off above 120
    assert list(without) == [0, 0, 1, 0, 0, 0, 0, 1]  # the on threshold alone


def _hysteresis_reference(q, on, off):
    state, out = False, []
    for x in q:
        if x > on:
            state = True
        elif x < off:
            state = False
        out.append(state)
    return out


def test_threshold_hysteresis_on_a_ramp():
    q = np.concatenate([np.linspace(0, 3, 31), np.linspace(3, 0, 31), np.linspace(0, 1.6, 9), np.linspace(1.6, 1.0, 5)])
    got = R.threshold(q, ">", 1.8, 1.3, hysteresis=True)
    assert list(got) == _hysteresis_reference(q, 1.8, 1.3)
    up = np.flatnonzero(np.diff(got.astype(int)) == 1)
    down = np.flatnonzero(np.diff(got.astype(int)) == -1)
    assert q[up[0] + 1] > 1.8 >= q[up[0]] and q[down[0] + 1] < 1.3 <= q[down[0]]
    neg = R.threshold(-q, "<", -1.8, -1.3, hysteresis=True)
    assert list(neg) == list(got)


def test_geometry_primitives_against_textbook_formulas():
    rng = np.random.default_rng(1)
    a, b, c, d = (rng.normal(size=(50, 3)) for _ in range(4))
    dist = R.plane_distance(a, b, c, d)
    for i in range(50):
        m = np.array([b[i] - a[i], c[i] - a[i], d[i] - a[i]])
        area = np.linalg.norm(np.cross(b[i] - a[i], c[i] - a[i]))
        assert dist[i] == pytest.approx(np.linalg.det(m) / area)  # triple product / base
    ang = R.angle(a, b, c, d)
    for i in range(50):
        u, v = b[i] - a[i], d[i] - c[i]
        # law of cosines on the triangle spanned by u and v
        cosv = (u @ u + v @ v - (u - v) @ (u - v)) / (2 * math.sqrt(u @ u) * math.sqrt(v @ v))
        assert ang[i] == pytest.approx(math.degrees(math.acos(cosv)), abs=1e-9)
    nd = R.normal_plane_distance(a, b, c, d)
    assert nd == pytest.approx(np.einsum("ij,ij->i", d - c, (b - a) / np.linalg.norm(b - a, axis=1)[:, None]))


def test_knee_bent_and_foot_raised_on_constructed_poses():
    # right knee bent to 90 degrees: shin points backward; the foot is lifted to knee height - 0.4 m
    knee = np.array(STAND["rfemur"])
    bent = {"rtibia": tuple(knee + [0, 0.42, 0]), "rfoot": tuple(knee + [0, 0.42, -0.06]),
            "rtoes": tuple(knee + [0, 0.42, -0.06])}
    d = body([{}, bent, {}])
    assert list(bits_of(d, "thesis19", "rknee_bent")) == [0, 1, 0]
    # ankle at 0.5 m above the lowest other joint (left toes 0.02): 0.48 > 1.2 hl = 0.36
    assert list(bits_of(d, "thesis19", "rfoot_raised")) == [0, 1, 0]
    assert not bits_of(d, "thesis19", "lfoot_raised").any()


def test_jumping_body_raises_no_foot():
    """Heights count from the lowest joint of the pose, so a whole body in the air raises no foot."""
    up = {n: tuple(np.add(p, (0, 0, 0.6))) for n, p in STAND.items()}
    d = body([{}, up, {}])
    assert not bits_of(d, "mueller39", "rfoot_raised").any()
    assert not bits_of(d, "mueller39", "lhand_low").any()


def test_root_speed_feature_matches_the_velocity():
    speed = np.array([0.0, 0.3, 0.9, 1.2])  # m/s; on above 2.3 hl/s = 0.69 m/s
    for v in speed:
        frames = [{n: tuple(np.add(p, (0, -v * t / 30.0, 0))) for n, p in STAND.items()} for t in range(9)]
        got = bits_of(body(frames), "mueller39", "root_fast")
        assert got.all() == (v / HL > 2.3) and got.any() == (v / HL > 2.3)


def test_velocity_is_a_central_difference():
    x = np.cumsum(np.random.default_rng(2).normal(size=(40, 3)), axis=0)
    v = R.velocity(x, 30.0, 0.1)  # k = 2 frames each side
    assert v[10] == pytest.approx((x[12] - x[8]) * 30.0 / 4)
    assert v[0] == pytest.approx((x[2] - x[0]) * 30.0 / 2)


def test_pack_unpack_roundtrip():
    bits = np.random.default_rng(3).integers(0, 2, size=(100, 39)).astype(np.uint8)
    codes = R.pack(bits)
    assert codes.dtype == np.uint64
    assert (R.unpack(codes, 39) == bits).all()
    assert int(codes[0]) == sum(int(b) << i for i, b in enumerate(bits[0]))


def test_body_part_masks_select_limb_features():
    for set_name in R.FEATURE_SETS:
        feats = R.feature_set(set_name)
        sel = lambda part: {f.name for i, f in enumerate(feats)
                            if int(R.part_mask(set_name, NAMES, _part(part))) >> i & 1}
        upper, lower = sel("upper"), sel("lower")
        assert "relbow_bent" in upper and "rhand_above_neck" in upper and "rknee_bent" not in upper
        assert "rknee_bent" in lower and "lfoot_raised" in lower and "relbow_bent" not in lower
        assert not upper & lower


def _part(name):
    from motion_index.indexers.body_parts import resolve_joints
    return resolve_joints(NAMES, name)


def _transformed(d, rot_deg=0.0, shift=(0, 0, 0), scale=1.0):
    a = math.radians(rot_deg)
    m = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    return MotionData(d.joint_names, scale * (d.positions @ m.T) + shift, d.world, d.local, d.fps,
                      d.frame_map, scale * d.rest_offsets, d.name)


def _mirrored(d):
    """Left-right mirror: x -> -x and every l* joint swapped with its r* joint."""
    names = d.joint_names
    swap = [names.index(("r" + n[1:]) if n[0] == "l" and ("r" + n[1:]) in names else
                        ("l" + n[1:]) if n[0] == "r" and n != "root" and ("l" + n[1:]) in names else n)
            for n in names]
    flip = np.array([-1.0, 1, 1])
    return MotionData(names, d.positions[:, swap] * flip, d.world, d.local, d.fps, d.frame_map,
                      d.rest_offsets[swap] * flip, d.name)


@pytest.fixture(scope="module")
def real(amc_path):
    return {c: motion_data(load_clip(str(amc_path(c)))) for c in ("35_01", "05_04")}


@pytest.mark.parametrize("set_name", ["thesis19", "mueller39"])
def test_features_invariant_to_placement_and_size(real, set_name):
    for d in real.values():
        ref = R.compute(d, set_name)
        moved = R.compute(_transformed(d, 37.0, (3.0, -2.0, 0.5), 1.25), set_name)
        assert (ref != moved).mean() < 1e-3  # only threshold-grazing values may round differently


@pytest.mark.parametrize("set_name", ["thesis19", "mueller39"])
def test_left_and_right_features_mirror(real, set_name):
    names = [f.name for f in R.feature_set(set_name)]
    other = lambda n: ("l" + n[1:]) if n[0] == "r" and ("l" + n[1:]) in names else \
        ("r" + n[1:]) if n[0] == "l" and ("r" + n[1:]) in names else n
    perm = [names.index(other(n)) for n in names]
    for d in real.values():
        ref = R.compute(d, set_name)
        mir = R.compute(_mirrored(d), set_name)
        assert ref[:, perm].any()
        assert (mir != ref[:, perm]).mean() < 2e-3, [names[i] for i in np.flatnonzero((mir != ref[:, perm]).any(0))]


def test_missing_bones_are_named():
    d = body([{}])
    keep = [i for i, n in enumerate(NAMES) if n != "rwrist"]
    partial = MotionData([NAMES[i] for i in keep], d.positions[:, keep], d.world, d.local, 30.0,
                         d.frame_map, d.rest_offsets[keep], "handless")
    with pytest.raises(ValueError, match="rwrist.*handless"):
        R.compute(partial)


def test_comma_list_of_parts_and_bones_is_their_union():
    """``"upper,lower"`` selects the bones of both parts (each name is valid alone); a list mixing
    a part and a bone adds the bone; an unknown name among them is named."""
    from motion_index.indexers.body_parts import PARTS, resolve_joints
    from motion_index.io_amc.errors import ParameterError
    both = {NAMES[i] for i in resolve_joints(NAMES, "upper, lower")}
    assert both == {NAMES[i] for i in resolve_joints(NAMES, "upper")} | {NAMES[i] for i in resolve_joints(NAMES, "lower")}
    assert both == {n for n in NAMES if n in PARTS["upper"] or n in PARTS["lower"]}
    assert {NAMES[i] for i in resolve_joints(NAMES, "legs,head")} == {n for n in NAMES if n in PARTS["legs"]} | {"head"}
    assert resolve_joints(NAMES, "legs,all") == list(range(len(NAMES)))
    with pytest.raises(ParameterError, match="nosuchbone"):
        resolve_joints(NAMES, "legs,nosuchbone")
    with pytest.raises(ParameterError, match="bogus"):        # "all" does not hide an unknown name
        resolve_joints(NAMES, "all,bogus")
    for empty in ("", " , ,", []):
        with pytest.raises(ParameterError, match="no body part or bone given"):
            resolve_joints(NAMES, empty)
    with pytest.raises(ParameterError, match="unknown"):
        resolve_joints(NAMES, [["legs"]])
