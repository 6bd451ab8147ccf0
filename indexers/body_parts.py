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
    """Indices into ``joint_names`` for a part name, a comma list or a list of bone names.

    None or "all" selects every joint. Unknown names raise ParameterError naming them.
    """
    if joints is None:
        return list(range(len(joint_names)))
    if isinstance(joints, str):
        key = joints.strip().lower()
        if key in PARTS:
            names = PARTS[key]
            if names is None:
                return list(range(len(joint_names)))
        else:
            names = [n.strip() for n in joints.split(",") if n.strip()]
    else:
        names = list(joints)
    index = {n: i for i, n in enumerate(joint_names)}
    unknown = [n for n in names if n not in index and n not in sum((v or [] for v in PARTS.values()), [])]
    if unknown:
        raise ParameterError(f"unknown body part or bone(s): {', '.join(unknown)}; parts: {', '.join(PARTS)}")
    chosen = [index[n] for n in names if n in index]
    if not chosen:
        raise ParameterError(f"none of the bones {', '.join(names)} is in this skeleton")
    return chosen
