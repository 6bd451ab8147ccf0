"""The canonical body every skeleton maps to: CMU's 31 joints, and the one name table.

Canonical joints are named after the CMU ASF bones (``root``, ``lfemur``, ``thorax`` ...), so the
techniques, written for CMU bone names, work on every skeleton. A canonical joint ``X`` is the
segment that starts at the pivot of the source joint mapped to it and that the source joint's
rotation turns (``lThigh``, ``UpperLeg_L``, ``mixamorig:LeftUpLeg`` -> ``lfemur``: hip to knee).

``TABLE`` maps a *class* of joint to the canonical joints it fills, in order along the chain, and
to the names that belong to it. Names are compared normalised (:func:`normalise`): lower case,
without a namespace (``mixamorig:``, ``Armature|``), a ``Bip01``/``Bip001`` prefix, separators and
the leading zeros of a separate number (``spine_01`` is ``spine1``), and with the side (``l``,
``left``, ``_L``, ``.L``, `` L ``...) taken off (:func:`split_side`). A prefix most joints' names
start with (``Character1_``, ``Skeleton_``; :func:`shared_prefix`) is taken off first, in
:func:`io_amc.bvh_canonical.map_skeleton`. A class with two slots fills them in chain order
(``LowerBack, Spine`` -> ``lowerback, upperback``; ``Neck, Neck1`` -> ``lowerneck, upperneck``;
``LeftHand`` -> ``lwrist``, a following ``LeftFingerBase`` -> ``lhand``); joints beyond the slots
and joints of no class (fingers, eyes, twist bones, props) are ignored; a slot a class of its own
fills (``LeftToeBase`` -> ``ltoes``) is that class's. The chest is the joint where the two arms
branch, whatever its name (``Spine2`` in Mixamo). A shoulder whose child is the elbow (Kinect's
``ShoulderLeft -> ElbowLeft``) is the upper arm, not a collar. A Blender duplicate suffix
(``LeftArm.001``, :func:`without_duplicate_suffix`) is ignored unless another joint already has
that name's class and side.

``REST`` is a CMU rest pose (subject 07 of the CMU database, left/right averaged): per joint its
CMU parent, direction (Y-up, facing +Z, left is +X), length in CMU units and ASF axis angles
(degrees, XYZ). It gives the canonical rest directions that rotations are expressed against and
the length ratios used to place joints a skeleton lacks.

``VERSION`` changes whenever the table or the conversion changes (it is part of the cache key).
"""

import re
from collections import Counter

VERSION = 10

# class: (canonical joints filled in chain order ("{s}" is the side, l or r), names)
TABLE = {
    # unsided
    "pelvis": (["root"], ["root", "hip", "hips", "pelvis", "bip01", "bip01pelvis", "spinebase"]),  # Kinect v2
    "torso": (["lowerback", "upperback"], ["lowerback", "upperback", "abdomen", "abdomen2", "spine", "spine0",
                                           "spine1", "spine2", "spine3", "spine4", "waist", "torso", "belly",
                                           "lowerspine", "middlespine", "midspine", "ab",  # OptiTrack's Ab
                                           "spinemid",  # Kinect v2
                                           "l5", "l3", "t12"]),  # Xsens MVN: Pelvis, L5, L3, T12, T8
    "chest": (["thorax"], ["thorax", "chest", "chest1", "chest2", "upperchest", "upperspine", "spineshoulder", "t8"]),
    "neck": (["lowerneck", "upperneck"], ["lowerneck", "upperneck", "neck", "neck1", "neck2", "neck01",
                                          "neck02"]),
    "head": (["head"], ["head"]),
    # sided (names without their side)
    "hipjoint": (["{s}hipjoint"], ["hipjoint"]),
    "thigh": (["{s}femur"], ["femur", "thigh", "upleg", "upperleg", "hip", "leg1"]),
    "shin": (["{s}tibia"], ["tibia", "shin", "leg", "lowerleg", "lowleg", "knee", "calf", "leg2"]),
    # Kinect's AnkleLeft, FootLeft: the ankle is the foot, the foot point starts the toes
    "foot": (["{s}foot", "{s}toes"], ["foot", "ankle"]),
    "toe": (["{s}toes"], ["toes", "toe", "toebase", "toe0", "toes0", "ball", "foottoes"]),
    # a collar followed by a shoulder (LeftCollar, LeftShoulder, LeftElbow ...): the shoulder is the arm
    "collar": (["{s}clavicle", "{s}humerus"], ["clavicle", "collar", "shoulder"]),
    "upperarm": (["{s}humerus"], ["humerus", "shldr", "upperarm", "uparm", "arm", "uarm"]),  # OptiTrack: LUArm
    "forearm": (["{s}radius"], ["radius", "forearm", "lowerarm", "lowarm", "elbow", "farm"]),  # ... LFArm
    "hand": (["{s}wrist", "{s}hand"], ["wrist", "hand", "fingerbase", "handbase"]),
    "fingers": (["{s}fingers"], ["fingers", "handindex1", "handmiddle1", "finger1",
                                 "handtip",                             # Kinect v2's HandTipLeft
                                 "fingerindex1", "fingermiddle1"]),     # Rokoko's LeftFingerIndex1
    "thumb": (["{s}thumb"], ["thumb", "thumb1", "handthumb1", "finger0",  # 3ds Max Biped: Finger0 is the thumb
                             "fingerthumb1"]),                          # Rokoko's LeftFingerThumb1
}

# CMU rest pose: joint: (parent, direction, length (CMU units), axis (degrees XYZ)); right = mirror of left
_LEFT_REST = {
    "lhipjoint": ("root", (0.674, -0.663, 0.324), 2.62, (0, 0, 0)),
    "lfemur": ("lhipjoint", (0.342, -0.940, 0.0), 7.04, (0, 0, 20)),
    "ltibia": ("lfemur", (0.342, -0.940, 0.0), 7.27, (0, 0, 20)),
    "lfoot": ("ltibia", (0.089, -0.245, 0.965), 2.06, (-90, 0, 20)),
    "ltoes": ("lfoot", (0.0, 0.0, 1.0), 1.03, (-90, 0, 20)),
    "lclavicle": ("thorax", (0.958, 0.276, 0.058), 3.40, (0, 0, 0)),
    "lhumerus": ("lclavicle", (1.0, 0.0, 0.0), 5.09, (180, -30, -90)),
    "lradius": ("lhumerus", (1.0, 0.0, 0.0), 3.36, (180, -30, -90)),
    "lwrist": ("lradius", (1.0, 0.0, 0.0), 1.68, (0, 90, 90)),
    "lhand": ("lwrist", (1.0, 0.0, 0.0), 0.71, (0, 90, 90)),
    "lfingers": ("lhand", (1.0, 0.0, 0.0), 0.57, (0, 90, 90)),
    "lthumb": ("lwrist", (0.7071, 0.0, 0.7071), 0.82, (-90, 45, 0)),
}
_SPINE_REST = {
    "lowerback": ("root", (-0.007, 0.9998, -0.017), 2.24, (0, 0, 0)),
    "upperback": ("lowerback", (0.025, 0.996, -0.087), 2.20, (0, 0, 0)),
    "thorax": ("upperback", (0.028, 0.997, -0.078), 2.21, (0, 0, 0)),
    "lowerneck": ("thorax", (-0.085, 0.978, 0.189), 1.46, (0, 0, 0)),
    "upperneck": ("lowerneck", (0.118, 0.969, -0.216), 1.51, (0, 0, 0)),
    "head": ("upperneck", (0.047, 0.994, -0.095), 1.53, (0, 0, 0)),
}


def _mirror(name, entry):
    parent, (x, y, z), length, (ax, ay, az) = entry
    return ("r" + name[1:], ("r" + parent[1:] if parent[0] == "l" else parent, (-x, y, z), length, (ax, -ay, -az)))


REST = {"root": (None, (0.0, 0.0, 0.0), 0.0, (0, 0, 0)), **_SPINE_REST, **_LEFT_REST,
        **dict(_mirror(n, e) for n, e in _LEFT_REST.items())}
# CMU ASF bone order (root first), the order of joints in every canonical MotionData
JOINTS = ["root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot",
          "rtoes", "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle", "lhumerus",
          "lradius", "lwrist", "lhand", "lfingers", "lthumb", "rclavicle", "rhumerus", "rradius", "rwrist",
          "rhand", "rfingers", "rthumb"]
# joints a skeleton must have for the techniques to mean anything
REQUIRED = ["root"]  # and two of lfemur, rfemur, thorax (the pelvis frame); see bvh_canonical.map_skeleton

_UNSIDED = {"pelvis", "torso", "chest", "neck", "head"}
_SIDE_WORDS = {"l": "l", "left": "l", "r": "r", "right": "r"}


_SEPARATORS = " _.-:|"


def shared_prefix(names):
    """The longest prefix, ending at a separator, that more than half of the names start with
    (``Character1_`` of MotionBuilder's HumanIK names, ``Skeleton_`` of OptiTrack's, beside a root
    or end joints without it), unless it is a side (``L_``, ``Left ``); "" when there is none."""
    names = list(names)
    counts = Counter()
    for n in names:
        counts.update({n[:i + 1] for i, c in enumerate(n[:-1]) if c in _SEPARATORS})
    good = [p for p, k in counts.items() if 2 * k > len(names) and normalise(p) not in _SIDE_WORDS]
    return max(good, key=len, default="")


def _bare(name):
    """The name without a namespace (``mixamorig:``, ``Armature|``), a ``Bip01``/``Bip001`` prefix
    and the leading zeros of a separate number (``spine_01`` -> ``spine_1``)."""
    name = re.split(r"[:|]", name)[-1].strip()
    name = re.sub(r"^bip\d+[\s_]+", "", name, flags=re.I)
    return re.sub(r"(?<=[\s_.\-])0+(?=\d)", "", name)


def normalise(name):
    """Lower case, no namespace (``mixamorig:``), no ``Bip01`` prefix, no separators."""
    return re.sub(r"[\s_.\-]+", "", _bare(name).lower())


def split_side(name):
    """(side 'l'/'r' or None, normalised name without the side) of a source joint name."""
    raw = _bare(name)
    m = re.fullmatch(r"(?i)(left|right|l|r)[\s_.\-]+(.+)", raw) or re.fullmatch(r"(?i)(.+?)[\s_.\-]+(left|right|l|r)", raw)
    if m:
        a, b = m.groups()
        side, rest = (a, b) if a.lower() in _SIDE_WORDS else (b, a)
        return _SIDE_WORDS[side.lower()], normalise(rest)
    n = normalise(raw)
    for word in ("left", "right"):
        if n.startswith(word) and len(n) > len(word):
            return _SIDE_WORDS[word], n[len(word):]
        if n.endswith(word) and len(n) > len(word):
            return _SIDE_WORDS[word], n[:-len(word)]
    if len(n) > 1 and n[0] in "lr" and n[0].isalpha():
        return n[0], n[1:]
    return None, n


_BY_NAME = {}
for _cls, (_slots, _names) in TABLE.items():
    for _n in _names:
        _BY_NAME.setdefault((_cls in _UNSIDED, _n), _cls)


_DUPLICATE = re.compile(r"\.\d{3}$")


def without_duplicate_suffix(name):
    """The name without a Blender duplicate suffix (``LeftArm.001`` -> ``LeftArm``), or None when
    it has none."""
    return _DUPLICATE.sub("", name) if _DUPLICATE.search(name) and len(name) > 4 else None


def classify(name):
    """(class, side) of a source joint name, or (None, None) when the table has no match.

    An unsided match of the whole name wins (``LowerBack`` is the torso, not a left "owerback")."""
    n = normalise(name)
    cls = _BY_NAME.get((True, n))
    if cls is not None:
        return cls, None
    side, base = split_side(name)
    if side is not None:
        cls = _BY_NAME.get((False, base))
        if cls is not None:
            return cls, side
    return None, None
