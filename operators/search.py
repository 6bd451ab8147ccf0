"""Find Similar: a query from the selected NLA strip, the active action or a library clip, ranked
against the library index, the results listed and placed on the NLA.

An armature query is sampled from the action's F-curves through the io_amc skeleton
(``importer.clip_from_action``), so an action edited after import is searched as it is now.
"""

import os
import time

import bpy
import numpy as np

from ..indexers.base import Query
from ..indexers.library.cache import CATALOGUE
from ..indexers.motion_data import INDEX_FPS, canonical_data, motion_data
from ..io_amc import AcclaimError, read_asf
from ..io_amc.symlinks import own_asf
from . import anim_compat as ac
from . import build_index, bvh_blender, bvh_source, results_nla, root_motion
from .results_shared import source_frame
from .state import SceneError, report_error, settings_of

# longest strip or action searched: it is sampled on the main thread (a strip dragged to a million
# frames took 25 s with features and over 300 s with pca_svd); a clip file is bounded by its size
MAX_QUERY_SECONDS = 600

_SKELETONS = {}  # asf path -> (mtime_ns, Skeleton)


def skeleton_for(obj, action):
    """The io_amc Skeleton the armature was built from (its ``asf_path``, else the ASF beside the
    action's source file)."""
    path = obj.get("asf_path") if obj is not None else None
    if not path and action is not None and action.get("source_path"):
        try:
            path = own_asf(action["source_path"])
        except AcclaimError:
            path = None
    if not path:
        raise SceneError(f"Armature {obj.name!r} was not imported from an ASF skeleton (File > Import > "
                         "Acclaim) and its bone names are not in the BVH name table (docs/bvh.md): "
                         "its bones cannot be read as CMU joints")
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        raise SceneError(f"The skeleton file of {obj.name!r} is missing: {path}") from None
    cached = _SKELETONS.get(path)
    if cached is None or cached[0] != mtime:
        cached = (mtime, read_asf(path))
        _SKELETONS[path] = cached
    return cached[1]


def active_armature(context):
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise SceneError("Make an imported armature active (the query is taken from it)")
    return obj


def selected_strip(obj):
    """(track, strip) of the selected NLA strip (the active one when several are selected)."""
    adt = obj.animation_data
    if adt is None:
        return None
    chosen = None
    for track in adt.nla_tracks:
        for strip in track.strips:
            if strip.select and (chosen is None or strip.active):
                chosen = (track, strip)
    return chosen


def animated_cmu_bones(action, skeleton, slot=None):
    names = {"root", *skeleton.bone_names}
    return sorted({b for b in (root_motion.bone_of(fc.data_path) for fc in ac.fcurves(action, slot))
                   if b in names})


def library_clip_of(index, action):
    """The library clip id the action was imported from ('' when none)."""
    src = action.get("source_path", "") if action is not None else ""
    if not src:
        return ""
    real = os.path.realpath(src)
    for clip in index.clips().values():
        if os.path.realpath(clip.path) == real:
            return clip.clip
    return ""


def query_data(context, obj, action, slot, a0, a1):
    """MotionData (at the index rate) of action frames a0..a1 on ``obj``: through its ASF skeleton
    for an armature imported from ASF/AMC, else through the canonical name table (an armature made
    by Blender's BVH importer)."""
    # an action keyed by hand has no frame_rate property: it plays at the scene's rate
    render = context.scene.render
    fps = float(action.get("frame_rate") or render.fps / render.fps_base)
    if (a1 - a0 + 1) / fps > MAX_QUERY_SECONDS:   # sampled on the main thread: it must stay short
        raise SceneError(f"{action.name!r} frames {a0}-{a1} last {(a1 - a0 + 1) / fps / 60:.0f} min at {fps:g} "
                         f"frames/s; a query may last {MAX_QUERY_SECONDS // 60} min: pick a strip of the part to find")
    if not obj.get("asf_path") and bvh_blender.is_bvh_armature(obj):
        animated = {root_motion.bone_of(fc.data_path) for fc in ac.fcurves(action, slot)}
        if not animated & set(obj.data.bones.keys()):
            raise SceneError(f"Action {action.name!r} animates none of the bones of {obj.name!r} "
                             "(nothing to compare)")
        canon = bvh_blender.canonical_from_armature(obj, action, a0, a1, slot, fps=fps)
        sampled = (canon.positions,)
        data = canonical_data(canon, INDEX_FPS)
    else:
        skeleton = skeleton_for(obj, action)
        if not animated_cmu_bones(action, skeleton, slot):
            raise SceneError(f"Action {action.name!r} animates none of the CMU bones of {obj.name!r} "
                             "(nothing to compare)")
        from .importer import clip_from_action
        clip = clip_from_action(action, obj, skeleton, a0, a1, fps=fps)
        sampled = (clip.translation, clip.rotations)   # every frame, before the index rate drops some
        data = motion_data(clip, INDEX_FPS)
    if not all(np.isfinite(a).all() for a in (data.positions, data.local, *sampled)):
        raise SceneError(f"Action {action.name!r} has keys that are not numbers (NaN or infinite) or rotations of "
                         f"length zero in frames {a0}-{a1}: fix those keys to search with it")
    return data


def armature_query(context, settings, index):
    """A Query from the active armature's selected strip or active action, and where it is."""
    obj = active_armature(context)
    if settings.query_source == "STRIP":
        found = selected_strip(obj)
        if found is None:
            raise SceneError(f"Select an NLA strip of {obj.name!r} (or choose Query: Active action)")
        track, strip = found
        action, slot = strip.action, strip.action_slot
        if action is None:
            raise SceneError(f"Strip {strip.name!r} has no action")
        a0, a1, frame = strip.action_frame_start, strip.action_frame_end, strip.frame_start
        where = f"strip {strip.name!r}"
    else:
        adt = obj.animation_data
        action = adt.action if adt else None
        if action is None:
            raise SceneError(f"{obj.name!r} has no active action (or choose Query: Selected strip)")
        slot = adt.action_slot
        a0, a1 = action.frame_range
        frame = a0
        where = f"action {action.name!r}"
    a0, a1 = int(round(a0)), int(round(a1))
    if a1 - a0 < 2:
        raise SceneError(f"The {where} is too short to search ({a1 - a0 + 1} frames)")
    data = query_data(context, obj, action, slot, a0, a1)
    own = library_clip_of(index, action)
    s0, s1 = source_frame(action, a0), source_frame(action, a1)
    if not own and not obj.get("asf_path") and bvh_blender.is_bvh_armature(obj):
        # File > Import > BVH records no file: the library clip whose motion it plays, verified
        found = bvh_source.verified_clip(index, obj, action, slot)
        if found is not None:
            own, first, ratio = found
            s0, s1 = (int(round(1.0 + (a - first) / ratio)) for a in (a0, a1))
    query = Query(data, clip=own, start=s0, end=s1, label=f"{obj.name}: {where} frames {a0}-{a1}")
    pos, yaw = root_motion.root_pose(obj, action, [a0], slot)
    mw = np.array(obj.matrix_world, dtype=np.float64)
    world = mw[:3, :3] @ pos[0] + mw[:3, 3]
    obj_yaw = float(np.arctan2(mw[1, 0], mw[0, 0]))
    return query, {"frame": int(round(frame)), "root": world, "heading": float(yaw[0]) + obj_yaw,
                   "object": obj}


def clip_query(settings, index):
    clip = settings.query_clip.strip()
    if not clip:
        raise SceneError("Type a library clip id (e.g. 35_01) for Query: Library clip")
    end = settings.query_end or _frames(index, clip)
    query = index.query(f"{clip}:{settings.query_start}-{end}")
    return query, {"frame": bpy.context.scene.frame_start, "root": None, "heading": 0.0, "object": None}


def _frames(index, clip):
    row = index.store.clips().get(clip)
    if row is not None and row.frames:
        return row.frames
    from ..io_amc import load_clip
    f = index.clip_path(clip)
    return load_clip(f.path, f.asf).frame_count


def run_search(context, settings):
    """Search and place the results; returns (matches, info, warnings). Raises the error family."""
    if build_index.is_building():
        raise SceneError("The index is being built: wait for it or cancel it")
    index = build_index.open_index(settings)
    name = settings.technique
    tech = build_index.make_technique(settings)
    no_index = SceneError(f"No {name} index of {index.library} yet: press Build Index first")
    if not os.path.isfile(os.path.join(index.cache_dir, CATALOGUE)):
        raise no_index  # checked first so a search never creates an empty cache
    entries = index.entries(tech, update=False)
    if not entries:
        raise no_index
    if settings.query_source == "CLIP":
        query, info = clip_query(settings, index)
    else:
        query, info = armature_query(context, settings, index)
    joints = None if settings.body_part == "all" else settings.body_part
    exclude = query.clip if (query.clip and not settings.include_self) else ""
    top = settings.top_k + (1 if exclude else 0)
    matches = index.search(query, tech, top=top, joints=joints, entries=entries)
    matches = [m for m in matches if m.clip != exclude][:settings.top_k]
    # a technique without a whole-clip mode still localises: show whole clips when asked
    whole = settings.mode == "WHOLE" and not build_index.mode_params(name, settings.mode)
    settings.query_has_root = info["root"] is not None
    if info["root"] is not None:
        settings.query_root = [float(v) for v in info["root"]]
        settings.query_heading = info["heading"]
    settings.query_frame = info["frame"]
    obj, warnings = results_nla.populate(context, settings, matches, info["frame"], whole=whole,
                                         labels=index.labels)
    settings.results_query = query.label
    settings.results_technique = name
    settings.results_higher_is_better = bool(getattr(tech, "higher_is_better", False))
    # a query from a result strip does not make the results armature the splice target
    source = info["object"]
    if source is not None and settings.splice_target is None and not results_nla.is_results_armature(settings, source):
        settings.splice_target = source
    return matches, info, warnings


class MOTIONINDEX_OT_search(bpy.types.Operator):
    """Find clips similar to the query (selected strip, active action or a library clip)"""

    bl_idname = "motion_index.search"
    bl_label = "Find Similar"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        settings = settings_of(context)
        if settings is None:
            return False
        if build_index.is_building():
            cls.poll_message_set("The index is being built")
            return False
        if settings.query_source != "CLIP":
            obj = context.active_object
            if obj is None or obj.type != "ARMATURE":
                cls.poll_message_set("Make an imported armature active")
                return False
        return True

    def execute(self, context):
        settings = context.scene.motion_index
        t0 = time.perf_counter()
        try:
            matches, info, warnings = run_search(context, settings)
        except Exception as e:
            return report_error(self, e, "Search failed: ")
        for w in warnings:
            self.report({"WARNING"}, w)
        seconds = time.perf_counter() - t0
        if not matches:
            msg = f"No results for {settings.results_query}"
        else:
            best = matches[0]
            msg = (f"{len(matches)} result(s) for {settings.results_query} with {settings.technique} "
                   f"in {seconds:.1f} s; best {best.clip} ({best.score:.3g})")
        settings.results_note = msg
        self.report({"INFO"}, msg)
        return {"FINISHED"}


CLASSES = (MOTIONINDEX_OT_search,)
