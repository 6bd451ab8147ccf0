"""Synthetic BVH files, one per naming flavour of the name table, with one shared body geometry.

Every flavour writes the same body (centimetres, Y-up, facing +Z, T-pose rest) and the same random
limb motion, under its own joint names, channel counts and orders, so the canonical positions of
the limbs must agree across flavours and with Blender's own BVH importer.
"""

import numpy as np
from scipy.spatial.transform import Rotation

# role: (parent role, offset cm); sides are filled in by the flavour ("l" +X, "r" -X)
BODY = [
    ("pelvis", None, (0.0, 95.0, 0.0)),
    ("torso", "pelvis", (0.0, 12.0, -1.0)),
    ("chest", "torso", (0.0, 16.0, 0.0)),
    ("neck", "chest", (0.0, 16.0, 1.0)),
    ("head", "neck", (0.0, 9.0, 0.0)),
]
SIDED = [
    ("thigh", "pelvis", (9.0, -6.0, 0.0)),
    ("shin", "thigh", (0.0, -42.0, 1.0)),
    ("foot", "shin", (0.0, -40.0, -2.0)),
    ("toe", "foot", (0.0, -6.0, 12.0)),
    ("collar", "chest", (3.0, 12.0, 0.0)),
    ("upperarm", "collar", (14.0, 0.0, 0.0)),
    ("forearm", "upperarm", (28.0, 0.0, 0.0)),
    ("hand", "forearm", (25.0, 0.0, 0.0)),
]
ENDS = {"head": (0.0, 18.0, 0.0), "toe": (0.0, 0.0, 6.0), "hand": (9.0, 0.0, 0.0)}

FLAVOURS = {
    # cgspeed's Daz-friendly conversion (as ../shared/cmu/bvh/NN_TT.bvh)
    "daz": {"pelvis": "hip", "torso": "abdomen", "chest": "chest", "neck": "neck", "head": "head",
            "thigh": "{s}Thigh", "shin": "{s}Shin", "foot": "{s}Foot", "toe": None, "collar": "{s}Collar",
            "upperarm": "{s}Shldr", "forearm": "{s}ForeArm", "hand": "{s}Hand",
            "_root": "Xposition Yposition Zposition Zrotation Yrotation Xrotation", "_joint": "Zrotation Xrotation Yrotation"},
    "mixamo": {"pelvis": "mixamorig:Hips", "torso": "mixamorig:Spine", "chest": "mixamorig:Spine2",
               "neck": "mixamorig:Neck", "head": "mixamorig:Head", "thigh": "mixamorig:{S}UpLeg",
               "shin": "mixamorig:{S}Leg", "foot": "mixamorig:{S}Foot", "toe": "mixamorig:{S}ToeBase",
               "collar": "mixamorig:{S}Shoulder", "upperarm": "mixamorig:{S}Arm",
               "forearm": "mixamorig:{S}ForeArm", "hand": "mixamorig:{S}Hand",
               "_root": "Xposition Yposition Zposition Zrotation Xrotation Yrotation",
               "_joint": "Xposition Yposition Zposition Zrotation Xrotation Yrotation"},
    # Bandai Namco style: _L/_R, 6 channels on every joint, an odd interleaved order
    "bandai": {"pelvis": "Hips", "torso": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
               "thigh": "UpperLeg_{L}", "shin": "LowerLeg_{L}", "foot": "Foot_{L}", "toe": "Toes_{L}",
               "collar": "Shoulder_{L}", "upperarm": "UpperArm_{L}", "forearm": "LowerArm_{L}", "hand": "Hand_{L}",
               "_root": "Yrotation Xposition Zrotation Yposition Xrotation Zposition",
               "_joint": "Yrotation Xposition Zrotation Yposition Xrotation Zposition"},
    "cmu": {"pelvis": "root", "torso": "lowerback", "chest": "thorax", "neck": "lowerneck", "head": "head",
            "thigh": "{s}femur", "shin": "{s}tibia", "foot": "{s}foot", "toe": "{s}toes", "collar": "{s}clavicle",
            "upperarm": "{s}humerus", "forearm": "{s}radius", "hand": "{s}wrist",
            "_root": "Xposition Yposition Zposition Zrotation Xrotation Yrotation", "_joint": "Xrotation Zrotation Yrotation"},
    "leftright": {"pelvis": "Hips", "torso": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
                  "thigh": "{S}Hip", "shin": "{S}Knee", "foot": "{S}Ankle", "toe": "{S}Toe", "collar": "{S}Collar",
                  "upperarm": "{S}Shoulder", "forearm": "{S}Elbow", "hand": "{S}Wrist",
                  "_root": "Xposition Yposition Zposition Yrotation Xrotation Zrotation", "_joint": "Yrotation Zrotation Xrotation"},
    "biped": {"pelvis": "Bip01 Pelvis", "torso": "Bip01 Spine", "chest": "Bip01 Spine1", "neck": "Bip01 Neck",
              "head": "Bip01 Head", "thigh": "Bip01 {L} Thigh", "shin": "Bip01 {L} Calf", "foot": "Bip01 {L} Foot",
              "toe": "Bip01 {L} Toe0", "collar": "Bip01 {L} Clavicle", "upperarm": "Bip01 {L} UpperArm",
              "forearm": "Bip01 {L} Forearm", "hand": "Bip01 {L} Hand",
              "_root": "Xposition Yposition Zposition Zrotation Xrotation Yrotation", "_joint": "Zrotation Xrotation Yrotation"},
}
# the canonical joint each role's pivot is the head of (independent of the code's table)
ROLE_CANONICAL = {"pelvis": "root", "thigh": "{s}femur", "shin": "{s}tibia", "foot": "{s}foot", "toe": "{s}toes",
                  "collar": "{s}clavicle", "upperarm": "{s}humerus", "forearm": "{s}radius", "hand": "{s}wrist",
                  "head": "head", "neck": "lowerneck", "chest": "thorax", "torso": "lowerback"}


def _name(pattern, side):
    return pattern.format(s=side, S="Left" if side == "l" else "Right", L=side.upper())


def skeleton(flavour):
    """[(name, parent index, offset, role, side)] in file order (parents first)."""
    f = FLAVOURS[flavour]
    joints, where = [], {}
    for role, parent, off in BODY:
        where[(role, None)] = len(joints)
        joints.append((_name(f[role], "l"), where.get((parent, None), -1), np.array(off), role, None))
    for side in "lr":
        sign = 1.0 if side == "l" else -1.0
        for role, parent, off in SIDED:
            if f.get(role) is None:
                continue
            pkey = (parent, None) if parent in ("pelvis", "chest") else (parent, side)
            where[(role, side)] = len(joints)
            joints.append((_name(f[role], side), where[pkey], np.array(off) * [sign, 1, 1], role, side))
    # file order must list children right after their parent's block: sort depth-first
    kids = {}
    for i, j in enumerate(joints):
        kids.setdefault(j[1], []).append(i)
    order = []

    def walk(i):
        order.append(i)
        for c in kids.get(i, []):
            walk(c)

    walk(0)
    new = {old: k for k, old in enumerate(order)}
    return [(joints[i][0], new.get(joints[i][1], -1), joints[i][2], joints[i][3], joints[i][4]) for i in order]


def motion_angles(frames, n_joints, seed=0):
    """Smooth random X, Y, Z angles (degrees) per joint and frame, plus a root path (cm)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, frames)[:, None, None]
    amp = rng.uniform(5, 40, (1, n_joints, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, n_joints, 3))
    angles = amp * np.sin(t * rng.uniform(0.5, 2.0, (1, n_joints, 3)) + phase)
    root = np.stack([20 * np.sin(t[:, 0, 0]), 95 + 3 * np.cos(2 * t[:, 0, 0]), 50 * t[:, 0, 0]], axis=1)
    return angles, root


def write(flavour, path, frames=40, seed=0, newline="\n", indent="\t", scale=1.0, tpose=False):
    """Write a flavour's BVH file; angles are shared by role and side across flavours."""
    f = FLAVOURS[flavour]
    joints = skeleton(flavour)
    roles = [(r, s) for _, _, _, r, s in joints]
    all_roles = [(r, None) for r, _, _ in BODY] + [(r, s) for s in "lr" for r, _, _ in SIDED]
    angles, root = motion_angles(frames, len(all_roles), seed)
    angles = angles[:, [all_roles.index(rs) for rs in roles]]
    if tpose:
        angles = np.concatenate([np.zeros_like(angles[:1]), angles], axis=0)
        root = np.concatenate([root[:1], root], axis=0)
    lines = ["HIERARCHY"]
    cols = []
    kids = {}
    for i, j in enumerate(joints):
        kids.setdefault(j[1], []).append(i)

    def block(i, d):
        name, parent, off, role, side = joints[i]
        pad = indent * d
        lines.append(f"{pad}{'ROOT' if parent < 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}{indent}OFFSET {' '.join(f'{v * scale:.6f}' for v in off)}")
        chans = (f["_root"] if parent < 0 else f["_joint"]).split()
        lines.append(f"{pad}{indent}CHANNELS {len(chans)} {' '.join(chans)}")
        order = "".join(c[0] for c in chans if c.endswith("rotation"))
        # the same rotation for this role in every flavour, written in this flavour's order
        # (scipy's upper-case orders are intrinsic, as BVH's: "ZXY" is Rz Rx Ry)
        euler = Rotation.from_euler("XYZ", angles[:, i], degrees=True).as_euler(order, degrees=True)
        for c in chans:
            if c.endswith("position"):
                k = "XYZ".index(c[0])
                cols.append(root[:, k] * scale if parent < 0 else np.full(len(root), off[k] * scale))
            else:
                cols.append(euler[:, order.index(c[0])])
        for c in kids.get(i, []):
            block(c, d + 1)
        if role in ENDS:
            end = np.array(ENDS[role]) * ([1 if side != "r" else -1, 1, 1])
            lines.extend([pad + indent + "End Site", pad + indent + "{",
                          f"{pad}{indent * 2}OFFSET {' '.join(f'{v * scale:.6f}' for v in end)}", pad + indent + "}"])
        elif role == "foot" and f.get("toe") is None:
            end = np.array([0.0, -6.0, 12.0]) * ([1 if side != "r" else -1, 1, 1])
            lines.extend([pad + indent + "End Site", pad + indent + "{",
                          f"{pad}{indent * 2}OFFSET {' '.join(f'{v * scale:.6f}' for v in end)}", pad + indent + "}"])
        lines.append(pad + "}")

    block(0, 0)
    data = np.stack(cols, axis=1)
    lines += ["MOTION", f"Frames: {len(data)}", "Frame Time: 0.0333333"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in data]
    with open(path, "w", newline="") as fh:
        fh.write(newline.join(lines) + newline)
    return joints
