"""Relational (boolean) features of poses, after Müller, Röder & Clausen (2005, 2006).

Two feature sets, computed vectorised over the frames of :class:`MotionData`:

* ``"thesis19"``: the 19 features of the thesis's Table 3.1, one threshold each, no hysteresis.
* ``"mueller39"``: the 39 features of Müller & Röder (2006) with on/off thresholds; with
  ``hysteresis=True`` a feature switches on above its on threshold and back off only below its off
  threshold (in between it keeps its previous value); without it the on threshold alone decides.

Joints. ``MotionData.positions`` holds the END point (tail) of each CMU bone, so a joint is named
here by the bone that ends at it (this is also how the thesis's table names them, e.g. "right knee
bent: rfemur, rhipjoint, rfemur, rtibia")::

    hip = lhipjoint   knee = lfemur    ankle = ltibia   toes = ltoes (toe tip)
    belly = lowerback chest = thorax   neck = lowerneck head top = head
    shoulder = lclavicle  elbow = lhumerus  wrist = lradius  hand = lwrist (the thesis's "wrist")

Elbow angles use the true wrist; every other hand feature uses the hand (as the thesis does).

Units. Thresholds are relative to the skeleton: hl = humerus length (mean of both sides), sw =
shoulder width (distance of the two shoulders at rest), hw = hip width (distance of the two hip
joints at rest), body = standing height (tibia + femur + spine + neck + head lengths); velocities in
hl per second, taken as central differences over a window of 0.1 s (0.25 s for hand moving
forward/up). "Height above the lowest point" is measured from the lowest joint of the pose that is
not part of the limb concerned (Müller's Y_min), so it works on uneven ground and in the air.
Plane normals are oriented so that each feature means what its name says for both body sides
(the thesis's table mirrors joint names, which would flip the normal of the left features).
Positions are Blender Z-up, so "up" is +z.
"""

from dataclasses import dataclass

import numpy as np
from ...io_amc.errors import ParameterError

UP = np.array([0.0, 0.0, 1.0])

# semantic joint -> CMU bone whose end point it is
JOINTS = {
    "root": "root",
    "lhip": "lhipjoint", "lknee": "lfemur", "lankle": "ltibia", "ltoes": "ltoes",
    "rhip": "rhipjoint", "rknee": "rfemur", "rankle": "rtibia", "rtoes": "rtoes",
    "belly": "lowerback", "chest": "thorax", "neck": "lowerneck", "upperneck": "upperneck",
    "head": "head",
    "lshoulder": "lclavicle", "lelbow": "lhumerus", "lwrist": "lradius", "lhand": "lwrist",
    "rshoulder": "rclavicle", "relbow": "rhumerus", "rwrist": "rradius", "rhand": "rwrist",
}

# bones that move with each limb end (excluded from that limb's "lowest point of the body")
_LIMB = {
    "lhand": ("lradius", "lwrist", "lhand", "lfingers", "lthumb"),
    "rhand": ("rradius", "rwrist", "rhand", "rfingers", "rthumb"),
    "lankle": ("ltibia", "lfoot", "ltoes"),
    "rankle": ("rtibia", "rfoot", "rtoes"),
}


@dataclass(frozen=True)
class Feature:
    """One boolean feature: ``quantity(pose)`` is a per-frame value in skeleton units; the feature is
    on when it is ``op`` ('>' or '<') the ``on`` threshold and (with hysteresis) goes off only when it
    passes the ``off`` threshold the other way. ``subject`` lists the bones whose motion the feature
    describes (for body-part queries)."""

    name: str
    title: str
    quantity: object
    op: str
    on: float
    off: float
    subject: tuple


class Pose:
    """Joint trajectories and body measures of one motion, with the geometric primitives."""

    def __init__(self, data):
        self.names = list(data.joint_names)
        self.index = {n: i for i, n in enumerate(self.names)}
        missing = sorted({b for b in JOINTS.values() if b not in self.index})
        if missing:
            raise ParameterError(f"relational features need the CMU bones {', '.join(missing)}; "
                             f"{data.name or 'this motion'} lacks them")
        self.positions = np.asarray(data.positions, dtype=np.float64)
        self.fps = float(data.fps)
        self.frames = len(self.positions)
        self.measures = body_measures(data)
        self._zmin = {}

    def p(self, joint):
        return self.positions[:, self.index[JOINTS.get(joint, joint)]]

    def zmin_without(self, limb):
        """Lowest z of the pose over every joint that does not move with ``limb``."""
        if limb not in self._zmin:
            drop = {self.index[b] for b in _LIMB.get(limb, ()) if b in self.index}
            keep = [j for j in range(len(self.names)) if j not in drop]
            self._zmin[limb] = self.positions[:, keep, 2].min(axis=1)
        return self._zmin[limb]

    def velocity(self, joint, window=0.1):
        return velocity(self.p(joint), self.fps, window)


def body_measures(data):
    """hl, sw, hw and body height (meters) from the rest bone vectors (CMU topology: the clavicles
    share the thorax as parent, the hip joints share the root)."""
    off = np.asarray(data.rest_offsets, dtype=np.float64)
    idx = {n: i for i, n in enumerate(data.joint_names)}

    def length(b):
        return float(np.linalg.norm(off[idx[b]]))

    hl = 0.5 * (length("lhumerus") + length("rhumerus"))
    sw = float(np.linalg.norm(off[idx["lclavicle"]] - off[idx["rclavicle"]]))
    hw = float(np.linalg.norm(off[idx["lhipjoint"]] - off[idx["rhipjoint"]]))
    legs = 0.5 * (length("lfemur") + length("ltibia") + length("rfemur") + length("rtibia"))
    spine = sum(length(b) for b in ("lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"))
    if min(hl, sw, hw) <= 0:
        raise ParameterError(f"{data.name or 'skeleton'}: zero humerus, shoulder or hip width")
    return {"hl": hl, "sw": sw, "hw": hw, "body": legs + spine}


# --- geometric primitives (vectorised over frames; arrays are (F, 3)) -------------------------

def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def plane_distance(a, b, c, d):
    """Signed distance of d from the plane through a, b, c, normal (b - a) x (c - a)."""
    n = _unit(np.cross(b - a, c - a))
    return np.einsum("ij,ij->i", d - a, n)


def normal_plane_distance(a, b, c, d):
    """Signed distance of d from the plane through c with normal a -> b."""
    return np.einsum("ij,ij->i", d - c, _unit(b - a))


def angle(a, b, c, d):
    """Angle in degrees between the directed segments a -> b and c -> d."""
    u, v = _unit(b - a), _unit(d - c)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0)))


def velocity(x, fps, window=0.1):
    """Central difference over about ``window`` seconds (one-sided at the ends); (F, 3)."""
    f = len(x)
    if f < 2:
        return np.zeros_like(x)
    k = max(1, int(round(window * fps / 2.0)))
    t = np.arange(f)
    hi, lo = np.minimum(t + k, f - 1), np.maximum(t - k, 0)
    return (x[hi] - x[lo]) * (fps / (hi - lo))[:, None]


def _dot(u, v):
    return np.einsum("ij,ij->i", u, v)


# --- the features --------------------------------------------------------------------------

def _forward(P):
    """Unit forward direction of the trunk: normal of the plane (neck, rhip, lhip)."""
    return _unit(np.cross(P.p("rhip") - P.p("neck"), P.p("lhip") - P.p("neck")))


def _hand_fwd(side):
    def q(P):
        v = P.velocity(side + "hand", 0.25) - P.velocity("neck", 0.25)
        return _dot(v, _forward(P)) / P.measures["hl"]
    return q


def _hand_up(side):
    def q(P):
        v = P.velocity(side + "hand", 0.25) - P.velocity("chest", 0.25)
        return _dot(v, _unit(P.p("chest") - P.p("belly"))) / P.measures["hl"]
    return q


def _above_neck(side, chest="chest"):
    def q(P):
        return normal_plane_distance(P.p(chest), P.p("neck"), P.p("neck"), P.p(side + "hand")) / P.measures["hl"]
    return q


def _bent(side, limb):
    a, b, c = {"arm": ("elbow", "shoulder", "wrist"), "leg": ("knee", "hip", "ankle")}[limb]
    return lambda P: angle(P.p(side + a), P.p(side + b), P.p(side + a), P.p(side + c))


def _hands_apart(P):
    return normal_plane_distance(P.p("lshoulder"), P.p("rshoulder"), P.p("lhand"), P.p("rhand")) / P.measures["sw"]


def _approach(a, b):
    """Speed at which joints a and b approach each other (positive = closer)."""
    def q(P):
        v = P.velocity(a) - P.velocity(b)
        return -_dot(v, _unit(P.p(a) - P.p(b))) / P.measures["hl"]
    return q


def _away_from_root(side):
    def q(P):
        v = P.velocity(side + "hand") - P.velocity("root")
        return _dot(v, _unit(P.p(side + "hand") - P.p("root"))) / P.measures["hl"]
    return q


def _speed(joint):
    return lambda P: np.linalg.norm(P.velocity(joint), axis=1) / P.measures["hl"]


def _leg_ahead(side, point="toes"):
    """Distance of this side's foot in front of the plane (root, other ankle, other hip)."""
    o = "l" if side == "r" else "r"

    def q(P):
        d = plane_distance(P.p("root"), P.p(o + "ankle"), P.p(o + "hip"), P.p(side + point))
        return d * (1.0 if side == "r" else -1.0) / P.measures["hl"]  # mirrored plane: flip
    return q


def _behind(side):
    lead = _leg_ahead(side, "ankle")
    return lambda P: -lead(P)


def _sideways(side):
    o = "l" if side == "r" else "r"
    return lambda P: normal_plane_distance(P.p(o + "hip"), P.p(side + "hip"), P.p(side + "hip"),
                                           P.p(side + "ankle")) / P.measures["hw"]


def _raised(end):
    return lambda P: (P.p(end)[:, 2] - P.zmin_without(end)) / P.measures["hl"]


def _hand_front(side):
    return lambda P: plane_distance(P.p("root"), P.p("lshoulder"), P.p("rshoulder"),
                                    P.p(side + "hand")) / P.measures["hl"]


def _root_behind(neck):
    return lambda P: plane_distance(P.p("rankle"), P.p(neck), P.p("lankle"), P.p("root")) / P.measures["hl"]


def _spine_tilt(neck):
    """|angle(neck -> root, up) - 90|: 0 for a horizontal spine, 90 upright."""
    up = np.broadcast_to(UP, (1, 3))

    def q(P):
        z = np.zeros((P.frames, 3))
        return np.abs(angle(P.p(neck), P.p("root"), z, z + up) - 90.0)
    return q


def _feet_apart(P):
    return np.abs(normal_plane_distance(P.p("lhip"), P.p("rhip"), P.p("lankle"), P.p("rankle"))) / P.measures["hl"]


def _legs_crossed(P):
    d = normal_plane_distance(P.p("lhip"), P.p("rhip"), P.p("lankle"), P.p("rankle"))
    return d / P.measures["hw"]  # < 0: right ankle left of the left ankle


def _feet_separating(P):
    return -_approach("lankle", "rankle")(P)


def _arm_abduction(side):
    return lambda P: angle(P.p("neck"), P.p("root"), P.p(side + "elbow"), P.p(side + "shoulder"))


def _thigh_abduction(side):
    return lambda P: angle(P.p("neck"), P.p("root"), P.p(side + "hip"), P.p(side + "knee"))


def _shoulders_rotated(side):
    def q(P):
        n = lambda j: plane_distance(P.p("rhip"), P.p("lhip"), P.p("neck"), P.p(j))
        d = n("lshoulder") - n("rshoulder")
        return (d if side == "r" else -d) / P.measures["hl"]
    return q


def _compact(P):
    z = P.positions[..., 2]
    return (z.max(axis=1) - z.min(axis=1)) / P.measures["body"]


def _spread(P):
    pts = np.stack([P.p(j)[:, :2] for j in ("lankle", "rankle", "lwrist", "rwrist", "head", "root")], axis=1)
    diff = pts[:, :, None, :] - pts[:, None, :, :]
    return np.sqrt((diff ** 2).sum(-1).max(axis=(1, 2))) / P.measures["hl"]


_ARM = {s: (f"{s}clavicle", f"{s}humerus", f"{s}radius", f"{s}wrist", f"{s}hand", f"{s}fingers", f"{s}thumb")
        for s in "lr"}
_LEG = {s: (f"{s}hipjoint", f"{s}femur", f"{s}tibia", f"{s}foot", f"{s}toes") for s in "lr"}
_HAND = {s: (f"{s}radius", f"{s}wrist", f"{s}hand") for s in "lr"}
_FOOT = {s: (f"{s}tibia", f"{s}foot", f"{s}toes") for s in "lr"}
_SIDE = {"r": "right", "l": "left"}


def _pair(fmt_name, fmt_title, make, op, on, off, subject):
    return [Feature(fmt_name.format(s=s), fmt_title.format(side=_SIDE[s]), make(s), op, on, off, subject(s))
            for s in "rl"]


THESIS19 = (
    _pair("{s}leg_ahead", "{side} leg ahead", lambda s: _leg_ahead(s), ">", 0.0, 0.0, lambda s: _LEG[s])
    + _pair("{s}leg_sideways", "{side} leg sideways", _sideways, ">", 1.2, 1.2, lambda s: _LEG[s])
    + _pair("{s}knee_bent", "{side} knee bent", lambda s: _bent(s, "leg"), "<", 110.0, 110.0, lambda s: _LEG[s])
    + _pair("{s}foot_raised", "{side} foot raised", lambda s: _raised(s + "ankle"), ">", 1.2, 1.2,
            lambda s: _FOOT[s])
    + _pair("{s}hand_front", "{side} hand reaching out to the front", _hand_front, ">", 1.0, 1.0,
            lambda s: _HAND[s])
    + _pair("{s}hand_above_neck", "{side} hand above neck", lambda s: _above_neck(s), ">", 0.2, 0.2,
            lambda s: _HAND[s])
    + _pair("{s}elbow_bent", "{side} elbow bent", lambda s: _bent(s, "arm"), "<", 110.0, 110.0,
            lambda s: _ARM[s])
    + [Feature("hands_apart", "hands far apart sideways", _hands_apart, ">", 2.5, 2.5, _HAND["l"] + _HAND["r"])]
    + _pair("{s}hand_low", "{side} hand lowered", lambda s: _raised(s + "hand"), "<", 1.2, 1.2,
            lambda s: _HAND[s])
    + [Feature("root_behind", "root behind frontal plane", _root_behind("upperneck"), ">", 0.5, 0.5, ("root",)),
       Feature("spine_horizontal", "spine horizontal (70-110 deg to up)", _spine_tilt("upperneck"), "<",
               20.0, 20.0, ("root", "lowerback", "upperback", "thorax"))]
)

MUELLER39 = (
    _pair("{s}hand_move_fwd", "{side} hand moving forward", _hand_fwd, ">", 1.8, 1.3, lambda s: _HAND[s])
    + _pair("{s}hand_above_neck", "{side} hand above neck", _above_neck, ">", 0.2, 0.0, lambda s: _HAND[s])
    + _pair("{s}hand_move_up", "{side} hand moving up", _hand_up, ">", 1.8, 1.3, lambda s: _HAND[s])
    + _pair("{s}elbow_bent", "{side} elbow bent", lambda s: _bent(s, "arm"), "<", 110.0, 120.0,
            lambda s: _ARM[s])
    + [Feature("hands_apart", "hands far apart sideways", _hands_apart, ">", 2.5, 2.0, _HAND["l"] + _HAND["r"]),
       Feature("hands_approach", "hands approaching each other", _approach("lhand", "rhand"), ">", 1.4, 1.2,
               _HAND["l"] + _HAND["r"])]
    + _pair("{s}hand_away_root", "{side} hand moving away from root", _away_from_root, ">", 1.4, 1.2,
            lambda s: _HAND[s])
    + _pair("{s}hand_fast", "{side} hand fast", lambda s: _speed(s + "hand"), ">", 2.5, 2.0, lambda s: _HAND[s])
    + _pair("{s}foot_behind", "{side} foot behind the other leg", _behind, ">", 0.375, 0.0, lambda s: _LEG[s])
    + _pair("{s}foot_raised", "{side} foot raised", lambda s: _raised(s + "ankle"), ">", 1.2, 1.0,
            lambda s: _FOOT[s])
    + [Feature("feet_apart", "feet far apart sideways", _feet_apart, ">", 2.1, 1.8, _FOOT["l"] + _FOOT["r"])]
    + _pair("{s}knee_bent", "{side} knee bent", lambda s: _bent(s, "leg"), "<", 110.0, 120.0, lambda s: _LEG[s])
    + [Feature("legs_crossed", "legs crossed", _legs_crossed, "<", -0.125, 0.0, _LEG["l"] + _LEG["r"]),
       Feature("feet_approach", "feet moving together", _approach("lankle", "rankle"), ">", 1.5, 1.3,
               _FOOT["l"] + _FOOT["r"]),
       Feature("feet_separate", "feet moving apart", _feet_separating, ">", 1.5, 1.3, _FOOT["l"] + _FOOT["r"])]
    + _pair("{s}foot_fast", "{side} foot fast", lambda s: _speed(s + "ankle"), ">", 2.5, 2.0, lambda s: _FOOT[s])
    + _pair("{s}arm_abducted", "{side} upper arm abducted", _arm_abduction, "<", 150.0, 155.0, lambda s: _ARM[s])
    + _pair("{s}thigh_abducted", "{side} thigh abducted or raised", _thigh_abduction, ">", 50.0, 45.0,
            lambda s: _LEG[s])
    + [Feature("root_behind", "root behind the feet-neck plane", _root_behind("neck"), ">", 0.5, 0.35, ("root",)),
       Feature("spine_horizontal", "spine horizontal", _spine_tilt("neck"), "<", 20.0, 30.0,
               ("root", "lowerback", "upperback", "thorax"))]
    + _pair("{s}hand_low", "{side} hand low", lambda s: _raised(s + "hand"), "<", 1.2, 1.4, lambda s: _HAND[s])
    + _pair("{s}shoulders_rotated", "shoulders rotated {side}", _shoulders_rotated, ">", 0.4, 0.35,
            lambda s: ("lowerback", "upperback", "thorax", "lclavicle", "rclavicle"))
    + [Feature("body_compact", "body compact vertically", _compact, "<", 0.8, 0.9, ("root",)),
       Feature("body_spread", "body spread horizontally", _spread, ">", 3.25, 3.0, ("root",)),
       Feature("root_fast", "root fast", _speed("root"), ">", 2.3, 2.0, ("root",))]
)

FEATURE_SETS = {"thesis19": THESIS19, "mueller39": MUELLER39}
# longest velocity window of each set (s): a query's first and last half-window of frames has only
# one-sided velocities, so its feature values there need not equal those of the same frames in a clip
VELOCITY_WINDOW = {"thesis19": 0.0, "mueller39": 0.25}


# the features of each set that measure a velocity: a single pose has none (``velocity`` gives 0), so a
# one-frame query cannot tell whether they hold (tests/test_features_short_query.py checks the list)
VELOCITY_FEATURES = {
    "thesis19": (),
    "mueller39": ("rhand_move_fwd", "lhand_move_fwd", "rhand_move_up", "lhand_move_up", "hands_approach",
                  "rhand_away_root", "lhand_away_root", "rhand_fast", "lhand_fast", "feet_approach",
                  "feet_separate", "rfoot_fast", "lfoot_fast", "root_fast"),
}


def velocity_mask(set_name):
    """uint64 mask of the set's velocity features."""
    names = [f.name for f in feature_set(set_name)]
    return np.uint64(sum(1 << names.index(n) for n in VELOCITY_FEATURES[set_name]))


def pose_unknown_mask(data, set_name, hysteresis=True):
    """uint64 mask of the features one pose (the first frame of ``data``) cannot decide: the
    velocity features, and with hysteresis those whose quantity lies between the off and on
    thresholds (in a clip their value there is that of the frames before)."""
    mask = int(velocity_mask(set_name))
    if hysteresis:
        q = quantities(data, set_name)[0]
        for i, f in enumerate(feature_set(set_name)):
            sign = 1.0 if f.op == ">" else -1.0
            if f.off is not None and f.off != f.on and sign * f.off < sign * q[i] <= sign * f.on:
                mask |= 1 << i
    return np.uint64(mask)


def edge_rows(set_name, fps):
    """Rows at each end of a motion whose velocity window is cut short."""
    w = VELOCITY_WINDOW[set_name]
    return max(1, int(round(w * fps / 2.0))) if w else 0


def feature_set(name):
    try:
        return FEATURE_SETS[name]
    except KeyError:
        raise ParameterError(f"unknown feature set {name!r}; choose from {', '.join(FEATURE_SETS)}") from None


def threshold(q, op, on, off=None, hysteresis=False):
    """Boolean frames of quantity ``q``: ``q op on``; with hysteresis a frame between the two
    thresholds keeps the previous frame's value (the first such frames count as off)."""
    q = np.asarray(q, dtype=np.float64)
    sign = 1.0 if op == ">" else -1.0
    if op not in (">", "<"):
        raise ParameterError(f"op must be '>' or '<', not {op!r}")
    strict = sign * q > sign * on
    if not hysteresis or off is None or off == on:
        return strict
    loose = sign * q > sign * off  # off threshold is looser
    decided = strict | ~loose
    idx = np.where(decided, np.arange(len(q)), -1)
    last = np.maximum.accumulate(idx) if len(q) else idx
    return np.where(last >= 0, strict[np.maximum(last, 0)], False)


def quantities(data, set_name="mueller39"):
    """(F, f) float array of every feature's underlying quantity."""
    P = Pose(data)
    feats = feature_set(set_name)
    return np.stack([f.quantity(P) for f in feats], axis=1) if P.frames else np.zeros((0, len(feats)))


def compute(data, set_name="mueller39", hysteresis=True):
    """(F, f) uint8 feature bits of a :class:`MotionData`."""
    feats = feature_set(set_name)
    q = quantities(data, set_name)
    bits = np.zeros(q.shape, dtype=np.uint8)
    for i, f in enumerate(feats):
        bits[:, i] = threshold(q[:, i], f.op, f.on, f.off, hysteresis)
    return bits


def pack(bits):
    """Frame bits (F, f <= 64) -> one uint64 code per frame (feature i is bit i)."""
    bits = np.asarray(bits)
    if bits.shape[1] > 64:
        raise ParameterError("at most 64 features fit a uint64 code")
    weights = np.left_shift(np.uint64(1), np.arange(bits.shape[1], dtype=np.uint64))
    return (bits.astype(np.uint64) * weights).sum(axis=1, dtype=np.uint64)


def unpack(codes, n):
    codes = np.asarray(codes, dtype=np.uint64)
    return ((codes[:, None] >> np.arange(n, dtype=np.uint64)) & np.uint64(1)).astype(np.uint8)


def part_mask(set_name, joint_names, selected):
    """uint64 mask of the features whose subject bones all lie in the selected joints."""
    chosen = {joint_names[i] for i in selected}
    mask = 0
    for i, f in enumerate(feature_set(set_name)):
        if all(b in chosen for b in f.subject):
            mask |= 1 << i
    return np.uint64(mask)


def full_mask(set_name):
    return np.uint64((1 << len(feature_set(set_name))) - 1)
