"""BVH clips in Blender: imported with Blender's own BVH importer, and read back from an armature
that importer made (for Find Similar), its bones mapped through the canonical name table.

Import options that matter here: ``global_scale`` is the meters per file unit the reader finds
from the skeleton's size (so a cm file and an inch file come in at true size), the frame rate is
the scene's (``use_fps_scale`` when the file's Frame Time differs; the action's ``frame_rate`` and
``source_frame_rate`` say so, as for AMC results) and ``rotate_mode`` NATIVE (each bone keeps the
file's Euler order, so the keys are the file's angles). The file is read and checked by
:mod:`io_amc.bvh` first: a bad file raises AcclaimError and the scene is left as it was. A file the
reader takes and the importer refuses (a UTF-8 byte order mark, Latin-1 bytes in a name) is imported
from a cleaned copy in a temporary folder; the user's file is never changed.

Reading back inverts what the importer does (``import_bvh.py``): with R the bone's rest matrix in
the armature (Z-up, after the importer's axis conversion G), a pose rotation P is the file's local
rotation G^T R P R^T G, and a location l is the file position G^T R l / scale + OFFSET.
"""

import hashlib
import os
import tempfile

import bpy
import numpy as np

from ..io_amc.bvh import Bvh, BvhJoint, read_bvh
from ..io_amc.bvh_canonical import canonical_from_pose, canonical_motion, map_skeleton
from ..io_amc.errors import AcclaimError
from ..io_amc.rotations import euler_matrix, quat_to_matrix
from ..io_amc.skeleton import Y_UP_TO_Z_UP as G
from . import anim_compat as ac

BVH_PATH = "bvh_path"  # custom properties on armatures imported from BVH files
BVH_SCALE = "bvh_scale"
BVH_SIGNATURE = "bvh_signature"
EULER = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def signature(bvh):
    """Names, parents and offsets of a skeleton, hashed: equal for files of the same skeleton."""
    text = ";".join(f"{j.name}:{j.parent}:{np.round(j.offset, 3).tolist()}" for j in bvh.joints)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def armature_signature(obj):
    return obj.get(BVH_SIGNATURE, "") if obj is not None else ""


# Blender's importer's (axis_forward, axis_up) for each up axis the reader finds (bvh_canonical.up_turn):
# the same turn the index makes, so a Z-up file stands in the scene as it is searched
BLENDER_AXES = {"+Y": ("-Z", "Y"), "+Z": ("Y", "Z"), "-Z": ("-Y", "-Z"), "+X": ("-Z", "X"), "-X": ("-Z", "-X")}


def import_bvh(context, path, rotate_mode="NATIVE"):
    """(armature object, action, CanonicalMotion) of a BVH file, imported by Blender's importer
    (with the file's up axis, when the reader finds it is not Y)."""
    bvh = read_bvh(path)
    canon = canonical_motion(bvh)  # validates the file and finds its unit before the scene changes
    scene = context.scene
    scene_fps = scene.render.fps / scene.render.fps_base
    scaled = abs(scene_fps - canon.fps) > 1e-6
    objects, actions = set(bpy.data.objects), set(bpy.data.actions)
    forward, up = BLENDER_AXES[canon.up]
    options = dict(global_scale=float(canon.scale), rotate_mode=rotate_mode, axis_forward=forward, axis_up=up,
                   use_fps_scale=scaled, update_scene_fps=False, update_scene_duration=False, frame_start=1)
    try:
        _run_importer(path, options)
    except (RuntimeError, ValueError, IndexError, OSError) as e:  # leave nothing half-made behind
        remove_new(objects, actions)
        raise AcclaimError(path, None, f"Blender's BVH importer failed: {blender_reason(e)}") from None
    new = [o for o in bpy.data.objects if o not in objects and o.type == "ARMATURE"]
    if not new or new[0].animation_data is None or new[0].animation_data.action is None:
        remove_new(objects, actions)
        raise AcclaimError(path, None, "Blender's BVH importer made no animated armature")
    obj = new[0]
    action = obj.animation_data.action
    obj[BVH_PATH], obj[BVH_SCALE], obj[BVH_SIGNATURE] = str(path), float(canon.scale), signature(bvh)
    action["source_path"] = str(path)
    action["frame_rate"] = scene_fps if scaled else canon.fps
    action["source_frame_rate"] = canon.fps
    action["source_frames"] = canon.file_frames
    return obj, action, canon


def blender_reason(error):
    """One line of what Blender's importer said: the exception line of the Python traceback its
    error carries (``Error: Python: Traceback ... Exception: This is not a BVH file``)."""
    lines = [s.strip() for s in str(error).splitlines() if s.strip() and not s.startswith("Location:")]
    line = lines[-1] if lines else type(error).__name__
    for prefix in ("Error: ", "Exception: "):
        if line.startswith(prefix):
            line = line[len(prefix):]
    return line[:300]


def cleaned_bytes(path):
    """The file as Blender's importer can read it: UTF-8 text without a byte order mark (a file that is
    not UTF-8 taken as Latin-1, as the reader takes its bytes); None when the file is that already."""
    with open(path, "rb") as f:
        raw = f.read()
    data = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        data = data.decode("latin-1").encode("utf-8")
    return None if data == raw else data


def _run_importer(path, options):
    """Blender's importer on the file, or on a cleaned copy of it (:func:`cleaned_bytes`) of the same
    name (the armature and action are named after it) in a temporary folder removed afterwards: the
    user's file is never changed."""
    data = cleaned_bytes(path)
    if data is None:
        bpy.ops.import_anim.bvh(filepath=str(path), **options)
        return
    with tempfile.TemporaryDirectory(prefix="motion_index_bvh_") as folder:
        copy = os.path.join(folder, os.path.basename(str(path)))
        with open(copy, "wb") as f:
            f.write(data)
        try:
            bpy.ops.import_anim.bvh(filepath=copy, **options)
        except RuntimeError as e:   # said of the user's file, not of the copy
            raise RuntimeError(str(e).replace(copy, str(path))) from None


def remove_new(objects, actions):
    """Remove objects and actions that were not in the sets given (a failed import's leftovers)."""
    for o in [o for o in bpy.data.objects if o not in objects]:
        data = o.data
        bpy.data.objects.remove(o, do_unlink=True)
        if data is not None and getattr(data, "users", 1) == 0 and isinstance(data, bpy.types.Armature):
            bpy.data.armatures.remove(data)
    for a in [a for a in bpy.data.actions if a not in actions]:
        bpy.data.actions.remove(a)


def action_of_file(context, path):
    """(action, signature) of a BVH file for a results armature: imported, its temporary armature
    removed, the action kept."""
    obj, action, _ = import_bvh(context, path)
    sig = obj[BVH_SIGNATURE]
    data = obj.data
    obj.animation_data.action = None
    bpy.data.objects.remove(obj, do_unlink=True)
    if data is not None and data.users == 0:
        bpy.data.armatures.remove(data)
    return action, sig


# ------------------------------------------------------------------ reading an armature back

def _ordered_bones(obj):
    bones = list(obj.data.bones)
    depth = {}
    for b in bones:
        d, p = 0, b.parent
        while p is not None:
            d, p = d + 1, p.parent
        depth[b.name] = d
    return sorted(bones, key=lambda b: depth[b.name])


def skeleton_of(obj, scale):
    """A :class:`Bvh` skeleton (no motion) of an armature: bone heads relative to their parents,
    leaf tails as End Sites, in file axes (Y-up) and units (armature units / ``scale``)."""
    bones = _ordered_bones(obj)
    index = {b.name: i for i, b in enumerate(bones)}
    joints = []
    for b in bones:
        head = np.array(b.head_local, dtype=np.float64)
        parent = index[b.parent.name] if b.parent is not None else -1
        rel = head - (np.array(b.parent.head_local, dtype=np.float64) if b.parent is not None else 0.0)
        end = None
        if not b.children:
            end = G.T @ (np.array(b.tail_local, dtype=np.float64) - head) / scale
        joints.append(BvhJoint(b.name, parent, G.T @ rel / scale, (), end, 0))
        if parent >= 0:
            joints[parent].children.append(len(joints) - 1)
    return bones, Bvh(obj.get(BVH_PATH, obj.name), joints, 1.0, np.zeros((0, 0)))


def _rotation(pb, curves, path, frames):
    """Pose rotation matrices (F, 3, 3) of a pose bone from the action's F-curves."""
    mode = pb.rotation_mode
    n = len(frames)

    def channel(prop, count, default):
        out = np.empty((n, count))
        for i in range(count):
            fc = ac.find_fcurve(curves, f"{path}.{prop}", i)
            out[:, i] = ac.sample_fcurve(fc, frames) if fc is not None else default[i]
        return out

    if mode == "QUATERNION":
        return quat_to_matrix(channel("rotation_quaternion", 4, (1.0, 0.0, 0.0, 0.0)))
    if mode in EULER:
        e = channel("rotation_euler", 3, (0.0, 0.0, 0.0))
        return euler_matrix(e[:, ["XYZ".index(a) for a in mode]], mode)
    raise ValueError(f"bone {pb.name!r}: rotation mode {mode} is not supported")


def canonical_from_armature(obj, action, frame_start, frame_end, slot=None, fps=None, scale=None, frames=None):
    """CanonicalMotion of an armature Blender's BVH importer made (or any armature whose bones the
    name table maps), frames frame_start..frame_end of ``action`` (or the action frames ``frames``);
    AcclaimError (naming the bones it could not map) for an unknown skeleton. ``scale``: armature
    units per file unit (default the armature's ``bvh_scale``, else 1)."""
    scale = float(scale or obj.get(BVH_SCALE, 1.0) or 1.0)
    bones, bvh = skeleton_of(obj, scale)
    mapping = map_skeleton(bvh)
    if frames is None:
        frames = np.arange(int(frame_start), int(frame_end) + 1, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.float64)
    curves = ac.fcurves(action, slot)
    n, nj = len(frames), len(bones)
    world = np.empty((n, nj, 3, 3))
    heads = np.empty((n, nj, 3))
    for j, b in enumerate(bones):
        R = np.array(b.matrix_local, dtype=np.float64)[:3, :3]
        path = f'pose.bones["{b.name}"]'
        local = G.T @ R @ _rotation(obj.pose.bones[b.name], curves, path, frames) @ R.T @ G
        offset = bvh.joints[j].offset
        locs = [ac.find_fcurve(curves, f"{path}.location", i) for i in range(3)]
        if any(fc is not None for fc in locs):
            loc = np.stack([ac.sample_fcurve(fc, frames) if fc is not None else np.zeros(n) for fc in locs], axis=1)
            offset = (loc @ (G.T @ R).T) / scale + offset
        else:
            offset = np.broadcast_to(offset, (n, 3))
        p = bvh.joints[j].parent
        if p < 0:
            world[:, j], heads[:, j] = local, offset
        else:
            world[:, j] = world[:, p] @ local
            heads[:, j] = heads[:, p] + np.einsum("fab,fb->fa", world[:, p], offset)
    rate = float(fps or action.get("frame_rate") or 30.0)  # the rate of the sampled action frames
    bvh.frame_time = 1.0 / rate
    return canonical_from_pose(bvh, mapping, world, heads, name=obj.name)


def canonical_bones(obj):
    """{bone name: canonical joint} of a BVH armature: a mapped bone's own joint, an unmapped bone
    the joint of its nearest mapped ancestor (a finger goes with the hand); unmapped bones above
    every mapped one (Bandai's floor-level root) go with the pelvis."""
    bones, bvh = skeleton_of(obj, float(obj.get(BVH_SCALE, 1.0) or 1.0))
    by_joint = {j: c for c, j in map_skeleton(bvh).joints.items()}
    out = {}
    for j, b in enumerate(bones):
        k = j
        while k >= 0 and k not in by_joint:
            k = bvh.joints[k].parent
        out[b.name] = by_joint.get(k, "root")
    return out


def rest_scale(source, target):
    """(ratio, reason) between the rest skeletons of two BVH armatures: ratio k when ``target`` has
    ``source``'s bones (names, parents, rest orientations, rotation modes) with every bone head k
    times as far from the origin (the same file imported at another Scale, e.g. by File > Import >
    BVH at its default 1.0), else (None, the first difference in one sentence). The keys of one
    play on the other with their locations times k."""
    src, dst = source.data.bones, target.data.bones
    if set(src.keys()) != set(dst.keys()):
        return None, "other bone names"
    heads_s, heads_t = [], []
    for b in src:
        o = dst[b.name]
        if (b.parent.name if b.parent else None) != (o.parent.name if o.parent else None):
            return None, f"bone {b.name!r} has another parent"
        rs = np.array(b.matrix_local, dtype=np.float64)[:3, :3]
        rt = np.array(o.matrix_local, dtype=np.float64)[:3, :3]
        if np.abs(rs - rt).max() > 1e-3:
            return None, f"bone {b.name!r} has another rest orientation (imported with other axes?)"
        if source.pose.bones[b.name].rotation_mode != target.pose.bones[b.name].rotation_mode:
            return None, (f"bone {b.name!r} has rotation mode {target.pose.bones[b.name].rotation_mode}, not "
                          f"{source.pose.bones[b.name].rotation_mode} (import with Rotation: Native)")
        heads_s.append(np.array(b.head_local, dtype=np.float64))
        heads_t.append(np.array(o.head_local, dtype=np.float64))
    hs, ht = np.array(heads_s), np.array(heads_t)
    norm = float((hs * hs).sum())
    if norm <= 0:
        return None, "no bone lengths to compare"
    k = float((hs * ht).sum()) / norm
    if k <= 0 or np.abs(ht - k * hs).max() > 1e-3 * max(k * np.abs(hs).max(), 1e-9):
        return None, "other bone offsets"
    return k, ""


def is_bvh_armature(obj):
    """True for an armature Blender's BVH importer made through us, or whose bones the table maps."""
    if obj is None or obj.type != "ARMATURE":
        return False
    if obj.get(BVH_PATH):
        return True
    if obj.get("asf_path"):
        return False
    try:
        map_skeleton(skeleton_of(obj, 1.0)[1])
    except AcclaimError:
        return False
    return True
