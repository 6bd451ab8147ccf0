"""Build Blender armatures and actions from io_amc clips, and read actions back into clips.

The numpy side (bone convention, pose conversion, key arrays, parsing) is ``io_amc.bone_convention``;
this module only writes and reads Blender data. Import parses and converts everything first, then
builds; a failure while building removes whatever was created, leaving bpy.data as it was.
"""

import os

import bpy
import numpy as np
from mathutils import Matrix

from ..io_amc import AcclaimError, Rest
from ..io_amc.errors import ParameterError
from .selection import keep_selection, layer_objects, restore_selection, set_mode
from .state import SceneError
from ..io_amc.bone_convention import ROOT, BlenderRest, bone_path, convention_k, parse, prepare_clip  # noqa: F401
from ..io_amc.clip import CMU_FPS, Clip
from ..io_amc.units import auto_scale, rest_height, size_warning
from ..io_amc.rotations import euler_matrix, make_continuous, matrix_to_quat, quat_conjugate, quat_multiply
from ..io_amc.skeleton import Y_UP_TO_Z_UP as G
from . import anim_compat as ac

MAX_FRAME = 1048574  # Blender's last frame (MAXFRAME)


# ---------------------------------------------------------------- building (bpy)

class Created:
    """IDs made by one import, removed again if the import fails."""

    def __init__(self):
        self.objects, self.armatures, self.actions, self.tracks = [], [], [], []
        self.restore = []  # (object, previous action, previous slot)
        self.scenes = []   # (scene, its frame rate and range before the import changed them)
        self.selection = None  # (view layer, selection.keep_selection of it) before the import

    def keep_selection(self, context):
        """Remember the active object, its mode and the selection (once) before the import changes them."""
        if self.selection is None and context.view_layer is not None:
            self.selection = (context.view_layer, keep_selection(context.view_layer))

    def keep_scene(self, scene):
        """Remember ``scene``'s frame rate and range (once) before the import changes them."""
        if not any(s == scene for s, _ in self.scenes):
            self.scenes.append((scene, (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end)))

    def rollback(self):
        for scene, (fps, base, start, end) in reversed(self.scenes):
            try:
                scene.render.fps, scene.render.fps_base = fps, base
                scene.frame_start, scene.frame_end = start, end
            except (ReferenceError, RuntimeError, AttributeError):
                pass
        for obj, track in self.tracks:
            try:
                obj.animation_data.nla_tracks.remove(track)
            except (ReferenceError, RuntimeError, AttributeError):
                pass
        for obj, action, slot in self.restore:
            try:
                obj.animation_data.action = action
                if action is not None and slot is not None:
                    obj.animation_data.action_slot = slot
            except (ReferenceError, RuntimeError, AttributeError):
                pass
        for coll, kind in ((self.actions, bpy.data.actions), (self.objects, bpy.data.objects),
                           (self.armatures, bpy.data.armatures)):
            for idb in coll:
                try:
                    kind.remove(idb, do_unlink=True)
                except (ReferenceError, RuntimeError):
                    pass
        if self.selection is not None:
            restore_selection(*self.selection)



def _object_mode(context):
    obj = context.view_layer.objects.active if context.view_layer else None
    if obj is not None and obj.mode != 'OBJECT':
        set_mode(obj, 'OBJECT')


def _editable(collection):
    """Whether objects can be added to ``collection`` (not linked from a library, not an override)."""
    return collection.library is None and getattr(collection, "override_library", None) is None


def target_collection(context):
    """The collection a new object goes to: the active one, else (it is linked from a library, or a
    library override, where objects cannot be added) its nearest parent that can take it, as
    Blender's own Add menu does; the scene's collection at the top."""
    scene_collection = context.scene.collection
    active = context.collection or scene_collection
    if active == scene_collection or _editable(active):
        return active
    layer = context.view_layer.layer_collection if context.view_layer else None

    def path_to(lc, path):   # the layer collections from the top down to the active one
        path = path + [lc.collection]
        if lc.collection == active:
            return path
        for child in lc.children:
            found = path_to(child, path)
            if found:
                return found
        return None
    path = path_to(layer, []) if layer is not None else None
    for collection in reversed(path[:-1] if path else []):
        if collection == scene_collection or _editable(collection):
            return collection
    return scene_collection


def build_armature(context, name, brest, rotation_mode='QUATERNION', use_limits=False,
                   created=None):
    """An armature object in the active collection with one bone per joint, in rest pose."""
    name = ac.id_name(name)
    data = bpy.data.armatures.new(name)
    if created is not None:
        created.armatures.append(data)
    obj = bpy.data.objects.new(name, data)
    if created is not None:
        created.objects.append(obj)
    target_collection(context).objects.link(obj)
    _object_mode(context)
    for other in layer_objects(context.view_layer):
        other.select_set(False)
    context.view_layer.objects.active = obj
    obj.select_set(True)
    rest = brest.rest
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        edit = data.edit_bones
        for j, bone_name in enumerate(rest.names):
            eb = edit.new(bone_name)
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = (0.0, float(brest.lengths[j]), 0.0)
            m = Matrix(brest.p[j].tolist()).to_4x4()
            m.translation = brest.heads[j].tolist()
            eb.matrix = m
            if j:
                eb.parent = edit[rest.names[rest.parents[j]]]
                eb.use_connect = False
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    data["motion_index_scale"] = brest.scale
    data["motion_index_skeleton"] = rest.skeleton.subject
    obj["asf_path"] = rest.skeleton.path
    for j, bone_name in enumerate(rest.names):
        pb = obj.pose.bones[bone_name]
        pb.rotation_mode = 'QUATERNION' if rotation_mode == 'QUATERNION' else brest.euler_layout(j)[0]
        if use_limits:
            _add_limits(pb, brest, j)
    return obj


def _add_limits(pb, brest, j):
    """Limit Rotation (local space) from the ASF limits; axes without a dof are locked."""
    skeleton = brest.rest.skeleton
    if j == 0:
        return
    bone = skeleton.bones[j - 1]
    if not bone.limits or not brest.rest.dofs[j]:
        return
    rot_limits = [lim for d, lim in zip(bone.dof, bone.limits) if d.startswith("r")]
    order, layout = brest.euler_layout(j)
    lo, hi = np.zeros(3), np.zeros(3)
    for (col, axis, sign), (a, b) in zip(layout, rot_limits):
        lo[axis], hi[axis] = (a, b) if sign > 0 else (-b, -a)
    c = pb.constraints.new('LIMIT_ROTATION')
    c.name = "ASF limits"
    c.owner_space = 'LOCAL'
    c.euler_order = order
    for i, axis in enumerate("xyz"):
        setattr(c, f"use_limit_{axis}", True)
        setattr(c, f"min_{axis}", float(max(lo[i], -np.pi)))
        setattr(c, f"max_{axis}", float(min(hi[i], np.pi)))


def build_action(prepared, frame_start, created=None):
    """A layered action with the clip's keys (slot ``anim_compat.SLOT_NAME``)."""
    action, slot, bag = ac.new_action(bpy.data, prepared.name)
    if created is not None:
        created.actions.append(action)
    frames = frame_start + np.arange(prepared.n_frames, dtype=np.float64)
    groups = {}
    for data_path, index, group, values in prepared.channels:
        if group not in groups:
            groups[group] = ac.ensure_group(bag, group)
        ac.add_fcurve(bag, data_path, index, frames, values, groups[group])
    clip = prepared.clip
    action["source_path"] = clip.path
    action["frame_count"] = prepared.n_frames
    action["frame_rate"] = prepared.fps
    action["source_frames"] = prepared.source_frames
    action["source_frame_rate"] = prepared.source_fps
    action["complete"] = bool(clip.complete)
    action.use_fake_user = False
    return action, slot


def _layout_matches(obj, rest):
    bones = obj.data.bones if obj and obj.type == 'ARMATURE' else None
    return bones is not None and all(name in bones for name in rest.names)


AUTO, UNITS = "AUTO", "UNITS"


def _scale_for(skeleton, scale):
    """Blender units per file unit: None or 'AUTO' the Auto scale (``io_amc.units``), 'UNITS' the
    file's declared units, a number as given."""
    if scale is None or scale == AUTO:
        return auto_scale(skeleton)[0]
    if scale == UNITS:
        return skeleton.meters_per_unit
    return float(scale)


SCALE_OPTION = {AUTO: "Auto", UNITS: "File Units"}


def import_notes(skeleton, parsed, scale=None, armature=None):
    """(warnings, facts) for an import report: the skeleton's warnings, a size warning when the
    chosen Scale makes the figure shorter than 0.3 m or taller than 3 m, and per clip its frame
    rate and where it came from."""
    warnings = list(skeleton.warnings)
    if armature is not None:
        scale = armature.data.get("motion_index_scale", scale)
    option = SCALE_OPTION.get(AUTO if scale is None else scale, "Custom")
    text = size_warning(skeleton, _scale_for(skeleton, scale), option)
    if text:
        warnings.append(text)
    facts = []
    auto, reading = auto_scale(skeleton)
    if option == "Auto" and auto != skeleton.meters_per_unit:
        size = rest_height(skeleton)
        facts.append(f"skeleton {skeleton.subject!r} read in {reading}, {size * auto:.3g} m tall (its "
                     f"{skeleton.units_text} would make it {size * skeleton.meters_per_unit:.3g} m)")
    facts += [f"{clip.name}: {clip.fps:g} frames/s ({clip.fps_source})" for clip, _ in parsed]
    return warnings, facts


def import_clips(context, asf_path, amc_paths=(), *, scale=None, frame_start=1, fps=None,
                 set_scene_fps=False, rotation_mode='QUATERNION', use_limits=False,
                 keep_complete=False, armature=None, name=None):
    """Import one skeleton and any number of its motions.

    ``scale``: Blender units per file unit, or None/'AUTO' for the Auto scale (the file's units when
    they give a person-sized figure, else metres or the unit that does; ``io_amc.units``), or
    'UNITS' for the file's declared units;
    ``fps``: target frame rate (None keeps the clip's own: ``io_amc.frame_rate``; others resample);
    ``rotation_mode``: 'QUATERNION' or 'EULER' (the AMC's own angles, exact);
    ``armature``: an existing armature of the same layout to receive the actions (no new bones).
    Returns (armature_object, [actions]); the first action is active, the rest are muted NLA
    strips. Raises AcclaimError (or other errors) with bpy.data left unchanged.
    """
    amc_paths = [os.fspath(p) for p in amc_paths]
    skeleton, parsed = parse(os.fspath(asf_path), amc_paths, keep_complete)
    return build_import(context, skeleton, parsed, scale=scale, frame_start=frame_start, fps=fps,
                        set_scene_fps=set_scene_fps, rotation_mode=rotation_mode,
                        use_limits=use_limits, armature=armature, name=name)


def build_import(context, skeleton, parsed, *, scale=None, frame_start=1, fps=None,
                 set_scene_fps=False, rotation_mode='QUATERNION', use_limits=False,
                 armature=None, name=None, created=None):
    """Build from :func:`parse` output; rolls back on failure (its own ``created`` unless given)."""
    rest = parsed[0][0].rest if parsed else Rest(skeleton)
    if rotation_mode not in ('QUATERNION', 'EULER'):
        raise ParameterError(f"rotation mode must be QUATERNION or EULER, not {rotation_mode!r}")
    if armature is not None:
        if not _layout_matches(armature, rest):
            raise SceneError(f"armature {armature.name!r} does not have the bones of skeleton "
                             f"{skeleton.subject!r}")
        scale = armature.data.get("motion_index_scale", scale)
        root_mode = armature.pose.bones[ROOT].rotation_mode
        rotation_mode = 'QUATERNION' if root_mode == 'QUATERNION' else 'EULER'
    brest = BlenderRest(rest, _scale_for(skeleton, scale))
    prepared = [prepare_clip(clip, motion, brest, float(fps or clip.fps), rotation_mode)
                for clip, motion in parsed]
    last = int(frame_start) + max((p.n_frames for p in prepared), default=1) - 1
    if not (-MAX_FRAME <= int(frame_start) and last <= MAX_FRAME):
        raise SceneError(f"Start Frame {int(frame_start)}: the keys would span frames {int(frame_start)}-{last}, "
                         f"outside Blender's frames -{MAX_FRAME}..{MAX_FRAME}")
    own = created is None
    created = created or Created()
    try:
        if armature is None:
            created.keep_selection(context)
            obj = build_armature(context, name or skeleton.subject, brest, rotation_mode,
                                 use_limits, created)
        else:
            obj = armature
            adt = obj.animation_data
            created.restore.append((obj, adt.action if adt else None, adt.action_slot if adt else None))
        actions = []
        for k, prep in enumerate(prepared):
            action, slot = build_action(prep, frame_start, created)
            actions.append(action)
            if k == 0:
                ac.assign_action(obj, action, slot)
            else:
                track, _ = ac.park_on_nla(obj, action, frame_start, slot)
                created.tracks.append((obj, track))
        if set_scene_fps and prepared:
            created.keep_scene(context.scene)
            _set_scene_rate(context.scene, prepared[0].fps, frame_start,
                            max(p.n_frames for p in prepared))
    except BaseException:
        if own:
            created.rollback()
        raise
    return obj, actions


def _set_scene_rate(scene, fps, frame_start, n_frames):
    whole = max(1, int(round(fps)))
    scene.render.fps = whole
    scene.render.fps_base = whole / fps
    scene.frame_start = max(0, int(frame_start))  # a scene's range starts at 0 or later
    scene.frame_end = max(scene.frame_end, int(frame_start + n_frames - 1))


# ---------------------------------------------------------------- action -> clip

def clip_from_action(action, armature_obj, skeleton, frame_start=None, frame_end=None, fps=None):
    """The io_amc Clip an action encodes on ``armature_obj`` (built from ``skeleton``'s layout).

    Samples the F-curves at every frame of frame_start..frame_end (default: the action's range),
    turns pose rotations back into dof rotations M = K^-1 R K (K from the armature's own rest
    matrices) and the root location into the CMU translation, so io_amc FK reproduces the pose.
    """
    rest = Rest(skeleton)
    bones = armature_obj.data.bones
    scale = float(armature_obj.data.get("motion_index_scale", auto_scale(skeleton)[0]))
    if frame_start is None or frame_end is None:
        lo, hi = action.frame_range
        frame_start = int(round(lo)) if frame_start is None else frame_start
        frame_end = int(round(hi)) if frame_end is None else frame_end
    frames = np.arange(int(frame_start), int(frame_end) + 1, dtype=np.float64)
    n = len(frames)
    adt = armature_obj.animation_data
    slot = adt.action_slot if adt is not None and adt.action == action else None
    curves = ac.fcurves(action, slot)

    def channel(path, count, default):
        out = np.empty((n, count))
        for i in range(count):
            fc = ac.find_fcurve(curves, path, i)
            out[:, i] = ac.sample_fcurve(fc, frames) if fc is not None else default[i]
        return out

    rotations = np.zeros((n, len(rest), 4))
    rotations[..., 0] = 1.0
    translation = np.tile(np.asarray(skeleton.root_position, dtype=np.float64), (n, 1))
    for j, name in enumerate(rest.names):
        bone = bones.get(name)
        if bone is None:
            continue
        p = np.array(bone.matrix_local, dtype=np.float64)[:3, :3]
        k = p.T @ G @ rest.axes[j]
        pb = armature_obj.pose.bones[name]
        path = bone_path(name)
        mode = pb.rotation_mode
        if mode == 'QUATERNION':
            r = channel(path + ".rotation_quaternion", 4, (1.0, 0.0, 0.0, 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):   # a zero key: NaN, refused by the caller
                r = r / np.linalg.norm(r, axis=1, keepdims=True)
            r_mat = None
        elif mode in ('XYZ', 'XZY', 'YXZ', 'YZX', 'ZXY', 'ZYX'):
            e = channel(path + ".rotation_euler", 3, (0.0, 0.0, 0.0))
            cols = ["XYZ".index(a) for a in mode]
            r_mat = euler_matrix(e[:, cols], mode)
        else:
            raise SceneError(f"bone {name!r}: rotation mode {mode} is not supported")
        if r_mat is None:
            qk = matrix_to_quat(k)[None]
            rotations[:, j] = quat_multiply(quat_multiply(quat_conjugate(qk), r), qk)
        else:
            rotations[:, j] = matrix_to_quat(k.T @ r_mat @ k)
        if j == 0:
            loc = channel(path + ".location", 3, (0.0, 0.0, 0.0))
            head = np.array(bone.head_local, dtype=np.float64)
            world = loc @ p.T + head
            translation = (world / scale) @ G  # G^-1 = G^T, row form
    with np.errstate(invalid="ignore", divide="ignore"):
        rotations = make_continuous(rotations / np.linalg.norm(rotations, axis=-1, keepdims=True))
    if fps is None:
        fps = float(action.get("frame_rate", CMU_FPS))
    return Clip(action.name, skeleton, rest, translation, rotations, float(fps),
                str(action.get("source_path", "")), True)


__all__ = ["import_clips", "build_import", "parse", "clip_from_action", "BlenderRest",
           "convention_k", "Created", "AcclaimError"]
