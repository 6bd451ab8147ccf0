"""A BVH motion on the canonical body (:mod:`io_amc.canonical`): CMU joint positions and rotations.

``canonical_motion(read_bvh(path))`` maps the skeleton's joints through the name table, computes
positions of the 31 CMU joints (each the END of its CMU bone, as for AMC clips) in meters in
Blender's Z-up world, and rotations that mean the same as an AMC clip's:

* world rotation of joint X = (world rotation of the BVH joint that carries X) x A_X, where A_X
  turns the CMU rest pose of X into the BVH rest pose of X (found by walking down the canonical
  hierarchy: the pelvis and chest frames from their child directions, every other bone by the
  smallest turn from its parent's frame). So a pose has the same rotation whatever the rest pose.
* dof rotation ("local") M = C^-1 (W_parent^-1 W) C with the CMU rest axes C of the table.

Joints a skeleton lacks are placed on the line between the nearest joints it has, at the CMU
length ratios, and turn with the joint above them. The length unit is the one (m, cm, mm, inch)
that gives an adult's size; a T-pose first frame (every joint within 15 degrees of its rest rotation) is left
out. BVH files are taken as Y-up (as Blender's importer does by default), unless the figure stands
along X or Z instead in most frames (a Z-up file): it is then turned upright, with a warning.
"""

import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from . import canonical as cn
from .bvh import end_points, forward_kinematics, local_transforms
from .errors import AcclaimError, SkeletonWarning
from .rotations import euler_matrix, make_continuous, matrix_to_quat
from .skeleton import Y_UP_TO_Z_UP

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
BODY_M = 1.44  # femur + tibia + spine-to-head-top of CMU subject 07, meters (what units are judged by)

# chains of the canonical body: (anchor joint whose point starts the chain, joints outward)
CHAINS = [("root", ["lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head"])] + [
    c for s in "lr" for c in (
        ("root", [f"{s}hipjoint", f"{s}femur", f"{s}tibia", f"{s}foot", f"{s}toes"]),
        ("thorax", [f"{s}clavicle", f"{s}humerus", f"{s}radius", f"{s}wrist", f"{s}hand", f"{s}fingers"]),
        (f"{s}wrist", [f"{s}thumb"]))]
_INDEX = {n: i for i, n in enumerate(cn.JOINTS)}
_CHAIN_END = {n: chain[-1] for _, chain in CHAINS for n in chain}   # joint: the last joint of its chain


@dataclass
class Mapping:
    """``joints`` {canonical joint: BVH joint index}; ``ignored`` BVH joint names without a slot."""

    joints: dict
    ignored: list = field(default_factory=list)

    def describe(self, bvh):
        return ", ".join(f"{bvh.joints[j].name}->{c}" for c, j in self.joints.items())


LISTED_JOINTS = 40  # unmatched joints an error names (a file may have thousands)


def _depths(bvh):
    d = []
    for j in bvh.joints:
        d.append(0 if j.parent < 0 else d[j.parent] + 1)
    return d


def _ancestors(bvh, j):
    out = []
    while j >= 0:
        out.append(j)
        j = bvh.joints[j].parent
    return out


def map_skeleton(bvh):
    """:class:`Mapping` of a BVH skeleton onto the canonical joints; AcclaimError when joints the
    techniques need cannot be found (the message lists what was and was not matched)."""
    names = [j.name for j in bvh.joints]
    prefix = cn.shared_prefix(names)   # Character1_Hips, Character1_LeftUpLeg ...: classified without it
    classes = _classes(names, prefix)
    depth = _depths(bvh)
    found = {}
    for j, (cls, side) in enumerate(classes):
        if cls is not None:
            found.setdefault((cls, side), []).append(j)
    joints = {}
    # classes of two slots first: a slot a class of its own fills (collar's humerus: upperarm,
    # foot's toes: toe) is that class's
    for (cls, side), js in sorted(found.items(), key=lambda kv: len(cn.TABLE[kv[0][0]][0]) == 1):
        if cls in ("torso", "chest", "neck"):
            continue  # the spine is placed by structure below
        slots = cn.TABLE[cls][0]
        for slot, j in zip(slots, sorted(js, key=lambda k: (depth[k], k))):
            joints[slot.format(s=side)] = j
    for s in "lr":   # Kinect's ShoulderLeft -> ElbowLeft: a lone "shoulder" on the elbow is the upper arm
        c, r = joints.get(f"{s}clavicle"), joints.get(f"{s}radius")
        if c is not None and r is not None and f"{s}humerus" not in joints and bvh.joints[r].parent == c:
            joints[f"{s}humerus"] = joints.pop(f"{s}clavicle")
    pelvis = found.get(("pelvis", None), [])
    if len(pelvis) > 1:  # a floor-level "Root" above "Hips", or "Bip01" above "Bip01 Pelvis": the
        # pelvis is the deepest of them that the thighs hang from
        thighs = [joints[t] for t in ("lfemur", "rfemur") if t in joints]
        under = [p for p in pelvis if thighs and all(p in _ancestors(bvh, t) for t in thighs)]
        if under:
            joints["root"] = max(under, key=lambda k: (depth[k], -k))
    # the chest is where the arms branch: the deepest common ancestor of the two arms
    arms = [joints.get(f"{s}{b}") for s in "lr" for b in ("clavicle", "humerus")]
    left = next((a for a in arms[:2] if a is not None), None)
    right = next((a for a in arms[2:] if a is not None), None)
    spine = {j for (cls, _), js in found.items() if cls in ("torso", "chest", "neck") for j in js}
    root = joints.get("root")
    if left is not None and right is not None and root is not None:
        common = [a for a in _ancestors(bvh, bvh.joints[left].parent) if a in set(_ancestors(bvh, right))]
        chest = common[0] if common else None
        if chest is not None and chest != root and chest not in joints.values():
            joints["thorax"] = chest
            below = [a for a in reversed(_ancestors(bvh, chest)) if a in spine and a != chest]
            for slot, j in zip(["lowerback", "upperback"], below):
                joints[slot] = j
            head = joints.get("head")
            if head is not None:
                above = [a for a in reversed(_ancestors(bvh, bvh.joints[head].parent))
                         if a in spine and depth[a] > depth[chest]]
            else:  # a neck without a joint named like the head (Neck -> Neck1 -> End Site): the
                # neck joints hanging from the chest, one below the other; the chain's tip is the head's
                above, j = [], chest
                while True:
                    nxt = [c for c, joint in enumerate(bvh.joints) if joint.parent == j and classes[c][0] == "neck"]
                    if len(nxt) != 1:
                        break
                    j = nxt[0]
                    above.append(j)
            for slot, j in zip(["lowerneck", "upperneck"], above):
                joints[slot] = j
    missing = [c for c in cn.REQUIRED if c not in joints]
    if sum(c in joints for c in ("lfemur", "rfemur", "thorax")) < 2:
        missing += [c for c in ("lfemur", "rfemur", "thorax") if c not in joints and c not in missing]
    if missing:
        got = ", ".join(f"{bvh.joints[j].name}->{c}" for c, j in joints.items()) or "nothing"
        unmatched = [bvh.joints[j].name for j in range(len(bvh.joints)) if j not in joints.values()]
        listed = ", ".join(unmatched[:LISTED_JOINTS]) or "no other joint"
        if len(unmatched) > LISTED_JOINTS:
            listed += f" and {len(unmatched) - LISTED_JOINTS} more"
        raise AcclaimError(bvh.path, None, f"unknown skeleton: no joint found for {', '.join(missing)}; "
                                           f"matched {got}; no match for {listed} "
                                           "(see docs/bvh.md for the name table)")
    used = set(joints.values())
    return Mapping(dict(sorted(joints.items(), key=lambda kv: _INDEX[kv[0]])),
                   [j.name for k, j in enumerate(bvh.joints) if k not in used])


def _classes(names, prefix=""):
    """(class, side) of each joint name (:func:`canonical.classify`), the shared ``prefix`` taken
    off. A name with a Blender duplicate suffix (``LeftArm.001``) is classified without it unless
    another joint has that class and side already; it is then classified as it is written (as
    before: ``LeftLeg.001`` beside ``LeftLeg`` stays out of the way)."""
    bare = [n[len(prefix):] if prefix and n.startswith(prefix) else n for n in names]
    plain = [cn.without_duplicate_suffix(n) for n in bare]
    classes = [cn.classify(n) if p is None else None for n, p in zip(bare, plain)]
    taken = {c for c in classes if c is not None and c[0] is not None}
    for k, p in enumerate(plain):
        if p is not None:
            c = cn.classify(p)
            classes[k] = c if c[0] is not None and c not in taken else cn.classify(bare[k])
            taken.add(classes[k])
    return classes


def _tip(bvh, j, heads, ends):
    """Where joint j's own segment ends: its End Site, else the mean of its children's heads,
    else its estimated end (:func:`leaf_ends`), else its pivot (a zero-length bone)."""
    joint = bvh.joints[j]
    if joint.end_site is not None:
        return ends[:, j]
    if joint.children:
        return heads[:, joint.children].mean(axis=1)
    if np.all(np.isfinite(ends[:, j])):
        return ends[:, j]
    return heads[:, j]


def leaf_ends(bvh, mapping):
    """{BVH joint: end offset (3,), file units and axes} for the mapped leaf joints without an End
    Site (Kinect's, some exporters'), which would otherwise be bones of zero length.

    Blender's importer gives such a leaf a stub of 0.1 file units along +Y; here the leaf reaches
    the tip of its chain (as an End Site does: a hand's reaches the finger tips) with the length and
    direction that has in the CMU rest pose relative to the bone into the leaf: the CMU ratio of
    that length to the distance from the nearest mapped ancestor's head to the leaf's head, and its
    CMU direction turned as the table's pelvis frame turns onto the skeleton's rest
    (:func:`root_alignment`), then by the smallest turn taking that ancestor-to-leaf line onto the
    skeleton's (a foot without toes points forward, not on down the shin)."""
    owner = {}
    for c, j in mapping.joints.items():
        owner[j] = c   # JOINTS order: the outermost canonical joint a BVH joint carries
    leaves = [j for j, joint in enumerate(bvh.joints)
              if joint.end_site is None and not joint.children and j in owner and owner[j] != "root"]
    if not leaves:
        return {}
    rest_heads, rest_ends = _rest_bvh(bvh)
    rpos, _, _, _ = canonical_points(bvh, mapping, rest_heads, rest_ends)
    pelvis_frame = rpos[0, [_INDEX[n] for n in ("lhipjoint", "rhipjoint", "thorax")]]
    R0 = root_alignment(rpos[0]) if np.all(np.isfinite(pelvis_frame), axis=1).sum() >= 2 else np.eye(3)
    q_tail, q_head = cmu_rest_points()
    out = {}
    for j in leaves:
        a = bvh.joints[j].parent
        while a >= 0 and a not in owner:
            a = bvh.joints[a].parent
        if a < 0:
            continue
        x, y = _INDEX[owner[j]], _INDEX[owner[a]]
        span_cmu, span_file = q_head[x] - q_head[y], rest_heads[0, j] - rest_heads[0, a]
        if np.linalg.norm(span_cmu) < 1e-9 or np.linalg.norm(span_file) < 1e-9:
            continue
        bone = q_tail[_INDEX[_CHAIN_END[owner[j]]]] - q_head[x]   # to the chain's tip, as an End Site
        length = np.linalg.norm(span_file) * np.linalg.norm(bone) / np.linalg.norm(span_cmu)
        out[j] = length * (_swing(R0 @ span_cmu, span_file) @ R0 @ (bone / np.linalg.norm(bone)))
    return out


def _rest_lengths():
    return {n: e[2] for n, e in cn.REST.items()}


def canonical_points(bvh, mapping, heads, ends):
    """(positions, starts, carriers, absent): canonical joint end points (F, 31, 3) in file units and
    axes (NaN for chains the skeleton lacks), each canonical joint's start point {joint: (F, 3)}, the
    BVH joint whose rotation carries each canonical joint, and the chains the skeleton lacks."""
    frames = heads.shape[0]
    m = mapping.joints
    lengths = _rest_lengths()
    pos = np.full((frames, len(cn.JOINTS), 3), np.nan)
    carrier = {"root": m["root"]}
    pos[:, 0] = heads[:, m["root"]]
    start = {}  # head point of each canonical joint
    absent = []  # chains the skeleton lacks entirely: placed by :func:`fill_absent`
    for anchor, chain in CHAINS:
        k = len(chain)
        if not any(n in m for n in chain):
            absent.append((anchor, chain))
            for name in chain:
                carrier[name] = carrier.get(anchor, m["root"])
                start[name] = np.full((frames, 3), np.nan)
            continue
        pts = [None] * (k + 1)  # pts[i] = head of chain[i]; pts[k] = tip of the chain
        for i, name in enumerate(chain):
            if name in m:
                pts[i] = heads[:, m[name]]
        if pts[0] is None:
            pts[0] = pos[:, _INDEX[anchor]]  # the CMU bone starts where its parent ends
        last = max(i for i in range(k) if pts[i] is not None)
        owner = m.get(chain[last], carrier.get(anchor))
        pts[k] = _tip(bvh, owner, heads, ends) if chain[last] in m else pts[last]
        w = np.array([lengths[n] for n in chain])
        known = [i for i in range(k + 1) if pts[i] is not None]
        for a, b in zip(known[:-1], known[1:]):
            total = w[a:b].sum()
            for i in range(a + 1, b):
                f = w[a:i].sum() / total if total > 0 else 0.0
                pts[i] = pts[a] + f * (pts[b] - pts[a])
        current = carrier.get(anchor, m["root"])
        for i, name in enumerate(chain):
            current = m.get(name, current)
            carrier[name] = current
            start[name] = pts[i]
            pos[:, _INDEX[name]] = pts[i + 1]
    return pos, start, carrier, absent


def size_ratio(rest_pos, rest_start, absent):
    """File units per CMU unit, from the bones the skeleton has (for placing the ones it lacks)."""
    lengths = _rest_lengths()
    skip = {n for _, chain in absent for n in chain}
    have = [n for n in cn.JOINTS[1:] if n not in skip]
    mine = sum(float(np.linalg.norm(rest_pos[_INDEX[n]] - rest_start[n])) for n in have)
    cmu = sum(lengths[n] for n in have)
    return mine / cmu if cmu > 0 and mine > 0 else 1.0


def fill_absent(pos, start, absent, rotation, ratio):
    """Place the chains a skeleton lacks (e.g. the upper body of a legs-only file) in the CMU rest
    pose, scaled by ``ratio`` and turned by ``rotation`` (F, 3, 3): rigid with the pelvis."""
    q_tail, q_head = cmu_rest_points()
    for anchor, chain in absent:
        origin = pos[:, _INDEX[anchor]]
        base = q_tail[_INDEX[anchor]]
        for name in chain:
            start[name] = origin + ratio * np.einsum("fab,b->fa", rotation, q_head[_INDEX[name]] - base)
            pos[:, _INDEX[name]] = origin + ratio * np.einsum("fab,b->fa", rotation, q_tail[_INDEX[name]] - base)


def root_alignment(rest_pos):
    """A_root from the pelvis-to-hip and pelvis-to-chest directions the skeleton has (two suffice)."""
    q_tail, _ = cmu_rest_points()
    names = [n for n in ("lhipjoint", "rhipjoint", "thorax") if np.all(np.isfinite(rest_pos[_INDEX[n]]))]
    return _kabsch(np.array([q_tail[_INDEX[n]] for n in names]),
                   np.array([rest_pos[_INDEX[n]] - rest_pos[0] for n in names]))


def cmu_rest_points():
    """Tails (31, 3) and heads of the CMU rest pose of the table, CMU units, Y-up."""
    tails = np.zeros((len(cn.JOINTS), 3))
    heads = np.zeros_like(tails)
    for n in cn.JOINTS[1:]:
        parent, d, length, _ = cn.REST[n]
        heads[_INDEX[n]] = tails[_INDEX[parent]]
        tails[_INDEX[n]] = heads[_INDEX[n]] + length * np.asarray(d) / np.linalg.norm(d)
    return tails, heads


def _kabsch(a, b):
    """Rotation R (3, 3) with R a_i ~ b_i for rows a, b (N, 3)."""
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _swing(a, b):
    """Smallest rotation (3, 3) turning direction a to direction b (identity if either is zero)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-9 or nb < 1e-9:
        return np.eye(3)
    a, b = a / na, b / nb
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:  # opposite: half turn about any axis perpendicular to a
        p = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


# Rest differences up to this are left in the rotations of the pelvis, spine, neck and head: a
# converter that copied CMU rotations onto a T-pose skeleton of other proportions kept them (on
# 16_15_imusim-mb75, whose rest is subject 16's, aligning to the table's subject-07 rest put those
# joints 6-7 degrees off; any tolerance of 7 degrees or more makes them exact; on the NN_TT files
# 20 to 45 degrees give the same). Larger differences (Bandai's rest, with the spine along x) are
# aligned. Limb bones are always aligned: the hinge-plane twist needs their true rest direction.
REST_TOLERANCE_DEG = 20.0


def _angle(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def rest_alignment(rest_pos, rest_start, tolerance=None):
    """A_X (31, 3, 3): turns the CMU rest pose of each canonical joint into the skeleton's rest.
    A bone whose rest differs from the CMU rest (after its parent's alignment) by no more than
    ``tolerance`` degrees keeps its parent's alignment (see REST_TOLERANCE_DEG), except limb bones."""
    tolerance = REST_TOLERANCE_DEG if tolerance is None else tolerance
    q_tail, q_head = cmu_rest_points()
    i = _INDEX
    A = np.empty((len(cn.JOINTS), 3, 3))

    def pts(names, origin):
        q = np.array([q_tail[i[n]] - q_head[i[origin]] for n in names])
        b = np.array([rest_pos[i[n]] - rest_start[origin] for n in names])
        return q, b

    root_q = np.array([q_tail[i[n]] for n in ("lhipjoint", "rhipjoint", "thorax")])
    root_b = np.array([rest_pos[i[n]] - rest_pos[0] for n in ("lhipjoint", "rhipjoint", "thorax")])
    A[0] = _kabsch(root_q, root_b)
    if _angle(A[0]) <= tolerance:
        A[0] = np.eye(3)
    for n in cn.JOINTS[1:]:
        parent = cn.REST[n][0]
        Ap = A[i[parent]]
        if n == "thorax":
            q, b = pts(["thorax", "lclavicle", "rclavicle"], "thorax")
            A[i[n]] = _kabsch(q, b)
        else:
            qd = q_tail[i[n]] - q_head[i[n]]
            bd = rest_pos[i[n]] - rest_start[n]
            A[i[n]] = _swing(Ap @ qd, bd) @ Ap
        if n not in HINGES and _angle(Ap.T @ A[i[n]]) <= tolerance:
            A[i[n]] = Ap
    return A


# bone: (hinge plane from (bone, next bone), sign): in CMU clips the normal d_bone x d_next of the knee
# (femur, tibia) and elbow (humerus, radius) planes is +x of the bone's ASF axes, of the ankle plane
# (tibia, foot) -x of the foot's (measured on 07_01, 02_01, 16_15, 09_06: |cos| > 0.84 on every frame
# with the joint bent more than 17 degrees; median 0.99 to 1.000)
HINGES = {f"{s}{b}": (pair, sign) for s in "lr" for b, pair, sign in (
    ("femur", (f"{s}femur", f"{s}tibia"), 1.0), ("tibia", (f"{s}femur", f"{s}tibia"), 1.0),
    ("foot", (f"{s}tibia", f"{s}foot"), -1.0),
    ("humerus", (f"{s}humerus", f"{s}radius"), 1.0), ("radius", (f"{s}humerus", f"{s}radius"), 1.0))}
MIN_BEND = 0.3  # sine of the bend a frame needs to count for the twist


def _constant_twist(W, ix, rest_dir, rest_ref, target, weight):
    """W with bone ix turned about its rest axis by the one angle that best brings W rest_ref onto
    ``target`` (F, 3) over the frames (weighted circular mean; ``weight`` 0 leaves a frame out)."""
    rest_dir = rest_dir / np.linalg.norm(rest_dir)
    u = np.einsum("fab,b->fa", W[:, ix], rest_dir)
    x = np.einsum("fab,b->fa", W[:, ix], rest_ref)

    def flat(v):
        return v - np.sum(v * u, axis=1, keepdims=True) * u

    x, t = flat(x), flat(target)
    angle = np.arctan2(np.sum(u * np.cross(x, t), axis=1), np.sum(x * t, axis=1))
    weight = weight * np.linalg.norm(x, axis=1) * np.linalg.norm(t, axis=1)
    if not np.any(weight > 0):
        return W
    delta = float(np.arctan2(np.sum(weight * np.sin(angle)), np.sum(weight * np.cos(angle))))
    k = np.array([[0, -rest_dir[2], rest_dir[1]], [rest_dir[2], 0, -rest_dir[0]], [-rest_dir[1], rest_dir[0], 0]])
    W[:, ix] = W[:, ix] @ (np.eye(3) + np.sin(delta) * k + (1 - np.cos(delta)) * (k @ k))
    return W


def hinge_twist(W, pos, C):
    """World rotations (F, 31, 3, 3) with each limb bone's turn about its own axis set from the
    skeleton's geometry: one constant twist per bone (a converter's bone-roll convention is a
    constant). Limb bones: the weighted circular mean over the frames where the knee, elbow or
    ankle is bent, so that the bone's ASF x axis lies along the hinge plane's normal as in CMU clips.
    Bones whose hinge is never bent keep the rest-pose alignment. (Wrists and hands are left as the
    rest alignment makes them: a thumb as the reference made them worse on 16_15_imusim-mb75.)"""
    W = W.copy()
    q_tail, q_head = cmu_rest_points()
    for bone, ((a, b), sign) in HINGES.items():
        ia, ib, ix = _INDEX[a], _INDEX[b], _INDEX[bone]
        d1 = pos[:, ia] - pos[:, _INDEX[cn.REST[a][0]]]
        d2 = pos[:, ib] - pos[:, ia]
        n = np.cross(d1, d2)
        size = np.linalg.norm(d1, axis=1) * np.linalg.norm(d2, axis=1)
        w = np.linalg.norm(n, axis=1) / np.where(size > 0, size, 1.0)
        W = _constant_twist(W, ix, q_tail[ix] - q_head[ix], C[ix][:, 0], sign * n, np.where(w > MIN_BEND, 1.0, 0.0))
    return W


# fixed to their parent in CMU clips: the hip joints have no dof in any CMU ASF; the clavicles have
# two, but they are 0 on every frame of all 95 clips of ../shared/cmu (so a BVH clavicle that moves
# would only make the clip look unlike every AMC clip)
NO_DOF = ["lhipjoint", "rhipjoint", "lclavicle", "rclavicle"]
# the hand's joints turn with the forearm: their roll is a converter's convention no skeleton
# geometry pins down (MotionBuilder's wrists are 111 degrees off CMU's on 16_15), so any value
# would be a guess; the rest pose is the guess that is the same for every skeleton (cost: BVH
# clips carry no wrist motion in their rotations; positions keep it)
HAND = [f"{s}{b}" for s in "lr" for b in ("wrist", "hand", "fingers", "thumb")]
NO_TWIST = ["ltoes", "rtoes"]  # a hinge dof: no turn of the bone about itself


def _swing_many(a, b):
    """Smallest rotations (F, 3, 3) turning directions a (3,) into b (F, 3)."""
    a = a / np.linalg.norm(a)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    v = np.cross(a[None], b)
    c = np.sum(a[None] * b, axis=1)
    vx = np.zeros((len(b), 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx[:, 1, 0], vx[:, 2, 0], vx[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    f = 1.0 / np.maximum(1.0 + c, 1e-9)
    return np.eye(3)[None] + vx + (vx @ vx) * f[:, None, None]


def cmu_dof_semantics(W, pos, start):
    """Rotations that mean what the CMU clips hold: the hip joints, clavicles and the hand's joints
    turn with their parent (see NO_DOF, HAND), the toes turn from the foot by the smallest turn that points them where
    they point (no turn about themselves, as their CMU dof cannot make one)."""
    W = W.copy()
    q_tail, q_head = cmu_rest_points()
    for n in NO_DOF + HAND:  # parents come first in HAND (wrist, hand, fingers; thumb on the wrist)
        W[:, _INDEX[n]] = W[:, _INDEX[cn.REST[n][0]]]
    for n in NO_TWIST:
        i, p = _INDEX[n], _INDEX[cn.REST[n][0]]
        d = pos[:, i] - start[n]
        ok = np.linalg.norm(d, axis=1) > 1e-9
        if not ok.all():
            continue  # a zero-length bone keeps the rotation it has
        local = _swing_many(q_tail[i] - q_head[i], np.einsum("fba,fb->fa", W[:, p], d))
        W[:, i] = W[:, p] @ local
    return W


def cmu_axes():
    """C (31, 3, 3): the CMU rest axes of the table (ASF ``axis``, XYZ, degrees)."""
    return np.stack([euler_matrix(np.radians(cn.REST[n][3]), "XYZ") for n in cn.JOINTS])


def detect_unit(pos, path=None):
    """(unit name, meters per file unit): the unit that makes femur + tibia + spine an adult's;
    an AcclaimError naming ``path`` when the skeleton has no size (every OFFSET zero)."""
    i = _INDEX

    def seg(a, b):
        return np.linalg.norm(pos[:, i[a]] - pos[:, i[b]], axis=-1)

    legs = 0.5 * (seg("lhipjoint", "lfemur") + seg("lfemur", "ltibia") + seg("rhipjoint", "rfemur")
                  + seg("rfemur", "rtibia"))
    spine = seg("root", "lowerback") + sum(seg(a, b) for a, b in zip(
        ["lowerback", "upperback", "thorax", "lowerneck", "upperneck"],
        ["upperback", "thorax", "lowerneck", "upperneck", "head"]))
    size = float(np.median(legs + spine))
    if not size > 0:
        raise AcclaimError(path, None, "the skeleton has no size: its legs and spine measure 0 (are all OFFSETs zero?)")
    name = min(UNITS, key=lambda u: abs(np.log(size * UNITS[u] / BODY_M)))
    return name, UNITS[name], size


REST_LIKE_DEG = 15.0


def tpose_first_frame(bvh):
    """True when frame 1 is the skeleton's rest (T or bind) pose: every joint but the root within
    REST_LIKE_DEG of its rest rotation, as cgspeed's conversions write before the motion (their first
    frame deviates by at most 10.3 degrees; a motion frame of ../shared/cmu deviates by 100 or more)."""
    if bvh.frame_count < 2 or len(bvh.joints) < 2:
        return False
    first = type(bvh)(bvh.path, bvh.joints, bvh.frame_time, bvh.motion[:1], bvh.complete)
    rot, _ = local_transforms(first)
    cos = (np.trace(rot[0, 1:], axis1=-2, axis2=-1) - 1) / 2
    return bool(np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < REST_LIKE_DEG)


@dataclass
class CanonicalMotion:
    """The canonical form of a BVH clip: ``positions`` (F, 31, 3) meters, Blender Z-up; ``world``
    and ``local`` (F, 31, 4) quaternions as an AMC clip's MotionData has them; ``frame_map`` (F,)
    1-based file frames; ``rest_offsets`` (31, 3) bone vectors, meters, Blender axes;
    ``absent`` the canonical joints the skeleton lacks (placed at rest, not measured)."""

    name: str
    path: str
    fps: float
    positions: np.ndarray
    world: np.ndarray
    local: np.ndarray
    frame_map: np.ndarray
    rest_offsets: np.ndarray
    file_frames: int
    unit: str
    scale: float
    dropped_first: bool
    mapping: Mapping
    complete: bool = True
    joint_names: list = field(default_factory=lambda: list(cn.JOINTS))
    absent: tuple = ()
    warnings: tuple = ()   # what the reader doubts (a Frames count, a size no unit makes a person's, Z up)
    up: str = "+Y"         # the file's up axis (:func:`up_turn`); positions are upright whatever it is

    @property
    def parents(self):
        """Each canonical joint's parent index (-1 for the root): the CMU hierarchy."""
        return tuple(-1 if cn.REST[n][0] is None else cn.JOINTS.index(cn.REST[n][0]) for n in self.joint_names)


def _rest_bvh(bvh, leaves=None):
    """Rest heads and end points (1, J, 3): offsets only, no motion (``leaves``: :func:`leaf_ends`)."""
    heads = np.zeros((1, len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        heads[0, j] = joint.offset + (heads[0, joint.parent] if joint.parent >= 0 else 0)
    world = np.broadcast_to(np.eye(3), (1, len(bvh.joints), 3, 3))
    return heads, end_points(bvh, world, heads, leaves)


def canonical_motion(bvh, name=None, unit=None, drop_tpose=None):
    """:class:`CanonicalMotion` of a parsed BVH (``unit`` forces m/cm/mm/inch; ``drop_tpose``
    forces leaving frame 1 out or in)."""
    mapping = map_skeleton(bvh)
    if bvh.frame_count == 0:
        raise AcclaimError(bvh.path, None, "the file has no frames")
    world_b, heads = forward_kinematics(bvh)
    drop = tpose_first_frame(bvh) if drop_tpose is None else bool(drop_tpose)
    return canonical_from_pose(bvh, mapping, world_b, heads, name, unit, drop)


# the turns that bring a file's up axis to +Y (X and Z up; a figure upside down is left alone)
UP_TURNS = {"+Z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), "-Z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
            "+X": np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]]), "-X": np.array([[0, 1.0, 0], [-1, 0, 0], [0, 0, 1]])}
UPRIGHT = 0.5          # cos 60 degrees: a spine within 60 degrees of +Y stands upright
UP_COS = 0.866         # cos 30 degrees: a spine this close to X or Z (not upright) stands along it
UP_SHARE = 0.8         # ... in this share of the frames: that axis is the file's up
Y = np.array([0.0, 1.0, 0.0])


def upright_share(spine, axis=Y, cos=UPRIGHT):
    """The share of frames whose spine (F, 3) lies within acos(``cos``) of ``axis`` (3,)."""
    length = np.linalg.norm(spine, axis=1)
    return float(np.mean(spine @ axis > cos * length)) if len(spine) else 1.0


def body_axis(pos):
    """From between the feet to the head, per frame (F, 3) of canonical positions (F, 31, 3): up
    for a standing person, whatever the spine's lean."""
    return pos[:, _INDEX["head"]] - 0.5 * (pos[:, _INDEX["lfoot"]] + pos[:, _INDEX["rfoot"]])


def up_turn(body):
    """(name, turn) of the file's up axis when it is not +Y: a figure (its :func:`body_axis`)
    upright in fewer than half of its frames and within 30 degrees of one X or Z direction in 80%
    of them (a Z-up file); (None, None) otherwise (a figure tilted, upside down or rolling, or a
    four-legged one, is left as it is)."""
    if not len(body) or not np.all(np.isfinite(body)) or upright_share(body) >= 0.5:
        return None, None
    for name, turn in UP_TURNS.items():
        if upright_share(body @ turn.T, Y, UP_COS) >= UP_SHARE:
            return name, turn
    return None, None


def canonical_from_pose(bvh, mapping, world_b, heads, name=None, unit=None, drop=False):
    """:class:`CanonicalMotion` from a skeleton's posed world rotations (F, J, 3, 3) and heads
    (F, J, 3) in file units and axes (a parsed file's FK, or an armature sampled in Blender).
    A figure that stands along X or Z rather than Y (a Z-up file, :func:`up_turn`) is turned
    upright first, with a warning saying so."""
    leaves = leaf_ends(bvh, mapping)   # leaf joints without an End Site get one
    ends = end_points(bvh, world_b, heads, leaves)
    pos, start, carrier, absent = canonical_points(bvh, mapping, heads, ends)
    axis, turn = up_turn(body_axis(pos))
    if turn is not None:
        world_b, heads = turn[None, None] @ world_b, heads @ turn.T
        ends = end_points(bvh, world_b, heads, leaves)
        pos, start, carrier, absent = canonical_points(bvh, mapping, heads, ends)
    world_r = world_b   # posed rotations from the rest the alignment A is measured on
    rest_heads, rest_ends = _rest_bvh(bvh, leaves)
    rpos, rstart, _, _ = canonical_points(bvh, mapping, rest_heads, rest_ends)
    if turn is not None and up_turn(body_axis(rpos))[0] == axis:
        # a file written Z-up lies in its rest pose too: align the turned rest (as its Y-up twin's)
        rest_heads, rest_ends = rest_heads @ turn.T, rest_ends @ turn.T
        rpos, rstart, _, _ = canonical_points(bvh, mapping, rest_heads, rest_ends)
        world_r = world_b @ turn.T[None, None]
    if absent:
        rs = {k: v[0] for k, v in rstart.items()}
        ratio = size_ratio(rpos[0], rs, absent)
        fill_absent(rpos, rstart, absent, root_alignment(rpos[0])[None], ratio)
    A = rest_alignment(rpos[0], {k: v[0] for k, v in rstart.items()})
    if absent:
        fill_absent(pos, start, absent, world_r[:, mapping.joints["root"]] @ A[0], ratio)
    notes = []   # the reader's warnings were given when it read the file; these are this module's
    if unit is None:
        unit, scale, size = detect_unit(pos, getattr(bvh, "path", None))
        if not BODY_M / 2 <= size * scale <= 2 * BODY_M:
            notes.append(f"{bvh.path}: the skeleton's legs and spine measure {size * scale:.2f} m read in {unit}, "
                         f"far from a person's {BODY_M} m (none of {', '.join(UNITS)} fits): positions are out of "
                         "scale against other clips")
    else:
        scale = UNITS[unit]
    spine = pos[:, _INDEX["head"]] - pos[:, _INDEX["root"]]   # file axes, Y up
    if axis is not None:
        notes.append(f"{bvh.path}: the figure stands along the file's {axis} axis, not +Y, in "
                     f"{upright_share(body_axis(pos), Y, UP_COS):.0%} of its frames: read with {axis} up and "
                     "turned upright (BVH is Y-up by default, as in Blender's importer)")
    elif len(spine) and np.all(np.isfinite(spine)) and upright_share(spine) < 0.5:
        notes.append(f"{bvh.path}: the figure's spine is more than 60 degrees from upright in most frames; BVH is "
                     "read Y-up (as Blender's importer does): a figure lying down compares badly with "
                     "upright clips")
    frames = len(heads)
    keep = slice(1, None) if drop and frames > 1 else slice(None)
    frame_map = np.arange(1, frames + 1)[keep]
    pos = pos[keep]
    owners = np.array([carrier[n] for n in cn.JOINTS])
    W = world_r[keep][:, owners] @ A[None]  # (F, 31, 3, 3) file axes
    start = {n: v[keep] for n, v in start.items()}
    W = hinge_twist(W, pos, cmu_axes())
    W = cmu_dof_semantics(W, pos, start)
    parents = np.array([_INDEX[cn.REST[n][0]] if cn.REST[n][0] else 0 for n in cn.JOINTS])
    L = np.swapaxes(W[:, parents], -1, -2) @ W
    L[:, 0] = W[:, 0]
    C = cmu_axes()
    M = np.swapaxes(C, -1, -2)[None] @ L @ C[None]
    G = Y_UP_TO_Z_UP
    world = make_continuous(matrix_to_quat(G @ W @ G.T))
    local = make_continuous(matrix_to_quat(M))
    # bone vectors: the CMU rest directions with this skeleton's (median posed) lengths, measured from
    # the point the CMU bone starts at (so shoulder and hip widths mean what they mean on CMU)
    q_tail, q_head = cmu_rest_points()
    parent_tail = pos[:, parents]
    lengths = np.median(np.linalg.norm(pos - parent_tail, axis=-1), axis=0)
    dirs = q_tail - q_head
    norms = np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = np.where(norms > 0, dirs / np.where(norms > 0, norms, 1), 0.0)
    rest_offsets = scale * ((lengths[:, None] * dirs) @ G.T)
    rest_offsets[0] = 0.0
    name = name or os.path.splitext(os.path.basename(bvh.path))[0]
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(world)) and np.all(np.isfinite(local))):
        raise AcclaimError(bvh.path, None, "the skeleton's joints cannot be placed (degenerate offsets or values)")
    for text in notes:
        warnings.warn(SkeletonWarning(text), stacklevel=2)
    return CanonicalMotion(name, bvh.path, bvh.fps, scale * (pos @ G.T), world, local, frame_map,
                           rest_offsets, frames, unit, scale, bool(drop and frames > 1), mapping, bvh.complete,
                           absent=tuple(n for _, chain in absent for n in chain),
                           warnings=tuple(getattr(bvh, "warnings", ())) + tuple(notes),
                           up=axis or "+Y")
