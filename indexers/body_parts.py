"""Body parts as CMU bone names, for queries on part of the body."""

from ..io_amc.errors import ParameterError

LEGS = ["lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes"]
TORSO = ["lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"]
ARMS = ["lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb",
        "rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb"]

PARTS = {
    "all": None,
    "legs": LEGS,
    "lower": ["root"] + LEGS,
    "arms": ARMS,
    "upper": TORSO + ARMS,
    "left_arm": [b for b in ARMS if b.startswith("l")],
    "right_arm": [b for b in ARMS if b.startswith("r")],
    "left_leg": [b for b in LEGS if b.startswith("l")],
    "right_leg": [b for b in LEGS if b.startswith("r")],
}


def resolve_joints(joint_names, joints):
    """Indices into ``joint_names`` for a part name, a comma list of part and bone names, or a
    list of bone names (``"upper,lower"`` is every bone of either part).

    None or "all" selects every joint. Unknown names raise ParameterError naming them.
    """
    if joints is None:
        return list(range(len(joint_names)))
    items = joints.split(",") if isinstance(joints, str) else list(joints)
    items = [str(n).strip() for n in items if str(n).strip()]
    if not items:
        raise ParameterError(f"no body part or bone given; parts: {', '.join(PARTS)}")
    index = {n: i for i, n in enumerate(joint_names)}
    known = {b for v in PARTS.values() for b in (v or [])}
    unknown = [n for n in items if n.lower() not in PARTS and n not in index and n not in known]
    if unknown:
        raise ParameterError(f"unknown body part or bone(s): {_listed(unknown)}; parts: {', '.join(PARTS)}")
    if any(n.lower() == "all" for n in items):
        return list(range(len(joint_names)))
    names = []
    for n in items:
        part = PARTS.get(n.lower())
        for bone in (part if part is not None else [n]):
            if bone not in names:
                names.append(bone)
    chosen = [index[n] for n in names if n in index]
    if not chosen:
        raise ParameterError(f"none of the bones {_listed(names)} is in this skeleton")
    return chosen


def _listed(names, most=40):
    """At most ``most`` names and a count of the rest (a --joints of 15,000 names was a 109 KB line)."""
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")
