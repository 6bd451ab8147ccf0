"""Search results on the NLA: one muted track per result on a results armature.

Each matched clip is imported once as an action (found again by its ``source_path`` custom
property and the ``motion_index_result`` mark, so an action the user imported and edited is never
mistaken for the library clip) and placed as a strip cut to its matched range, all strips starting
at the query's frame, so the NLA editor shows the whole ranked list and a result is previewed by
soloing its track.

BVH results (:mod:`bvh_blender`) are imported with Blender's own BVH importer and placed the same
way, on one results armature per BVH skeleton (the results armature of an AMC result is built
from its ASF): a strip only moves bones of its own skeleton.
"""

import os

import bpy

from ..io_amc.symlinks import own_asf
from . import anim_compat as ac
from . import bvh_blender
from . import preview_state
from .results_shared import (RESULTS_MARK, ResultOperator, action_frame, first_key, is_results_armature,
                             leave_tweak_mode, result_track)
from .selection import is_alive, keep_selection, restore_selection
from .state import USER_ERRORS, SceneError, report_error, settings_of

RESULTS_NAME = "Motion Index Results"
RESULT_MARK = "motion_index_result"  # custom property on actions imported for results
SOURCE_STAMP = "motion_index_source_stamp"  # custom property on result actions: their file's size and time
BVH_RESULTS_NAME = "Motion Index Results BVH"


def is_bvh(path):
    return str(path).lower().endswith(".bvh")


def _real(path):
    return os.path.normcase(os.path.realpath(path)) if path else ""


# ---------------------------------------------------------------- importing results

def scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def file_stamp(path):
    """Size and modification time of a clip file ('' when it cannot be read): a result action
    imported from it is reused only while the file is unchanged."""
    try:
        st = os.stat(path)
    except OSError:
        return ""
    return f"{st.st_size} {st.st_mtime_ns}"


def mark_result(action, path):
    action[RESULT_MARK] = True
    action[SOURCE_STAMP] = file_stamp(path)


def cached_action(path, fps):
    """An action imported earlier for this clip file at this rate (marked as a result), while the
    file is as it was then, else None."""
    want, stamp = _real(path), file_stamp(path)
    for action in bpy.data.actions:
        if (action.get(RESULT_MARK) and _real(action.get("source_path", "")) == want
                and abs(float(action.get("frame_rate", 0.0)) - fps) < 1e-6
                and stamp and action.get(SOURCE_STAMP) == stamp):
            return action
    return None


def _forget_gone(settings):
    """Drop the BVH results armatures removed since (their pointer is None then)."""
    for i in reversed(range(len(settings.bvh_results_objects))):
        if settings.bvh_results_objects[i].object is None:
            settings.bvh_results_objects.remove(i)


def adopt_old_results(scene):
    """A file saved by a version from before the settings listed the BVH results armatures
    (``bvh_results_objects``, which only lists the add-on's own, not the user's copies): its BVH
    results armatures (marked, of a BVH skeleton, and named by a result row) are listed now, so
    its results preview, splice and clear as they did. A marked copy no row names stays the user's."""
    settings = getattr(scene, "motion_index", None)
    if settings is None or len(settings.bvh_results_objects):
        return
    names = {r.armature_name for r in settings.results if r.armature_name}
    for obj in list(scene.objects):
        if (obj.name in names and obj.type == "ARMATURE" and obj.get(RESULTS_MARK)
                and bvh_blender.armature_signature(obj) and obj != settings.results_object):
            settings.bvh_results_objects.add().object = obj


def results_armature(context, settings, path):
    """The results armature (created from this clip's skeleton on first use, without an action)."""
    from .importer import import_clips
    if is_bvh(path):
        return bvh_results_armature(context, settings, path), None
    obj = settings.results_object
    if (obj is not None and obj.name in context.scene.objects and obj.type == "ARMATURE"
            and not bvh_blender.armature_signature(obj)):
        return obj, None
    kept = keep_selection(context.view_layer)
    try:
        obj, _ = import_clips(context, own_asf(path), [], name=RESULTS_NAME)
    finally:
        restore_selection(context.view_layer, kept)
    obj[RESULTS_MARK] = True
    settings.results_object = obj
    return obj, None


def bvh_results_armature(context, settings, path):
    """The results armature of a BVH file's skeleton: found by its signature, else imported from
    the file (its own action is kept as this result's cached action)."""
    sig = bvh_blender.signature(bvh_blender.read_bvh(path))
    for obj in context.scene.objects:
        if is_results_armature(settings, obj) and bvh_blender.armature_signature(obj) == sig:
            return obj
    kept = keep_selection(context.view_layer)
    try:
        obj, action, _ = bvh_blender.import_bvh(context, path)
    finally:
        restore_selection(context.view_layer, kept)
    obj.name = BVH_RESULTS_NAME
    obj[RESULTS_MARK] = True
    _forget_gone(settings)
    settings.bvh_results_objects.add().object = obj
    mark_result(action, path)
    obj.animation_data.action = None
    return obj


def import_result_action(context, obj, path):
    """The action of a clip file for the results armature, at the scene's frame rate so results
    play in step with the scene (imported once per rate, then reused)."""
    from .importer import import_clips
    fps = scene_fps(context.scene)
    action = cached_action(path, fps)
    if action is not None:
        return action
    if is_bvh(path):
        if bvh_blender.armature_signature(obj) != bvh_blender.signature(bvh_blender.read_bvh(path)):
            raise SceneError(f"{obj.name!r} is not of the skeleton of {path}")
        kept = keep_selection(context.view_layer)
        try:
            action, _ = bvh_blender.action_of_file(context, path)
        except USER_ERRORS as e:
            raise SceneError(str(e)) from None
        finally:
            restore_selection(context.view_layer, kept)
        mark_result(action, path)
        return action
    kept = keep_selection(context.view_layer)
    adt = obj.animation_data
    before = adt.action if adt else None
    try:
        _, actions = import_clips(context, own_asf(path), [path], armature=obj, fps=fps)
    except USER_ERRORS as e:
        raise SceneError(str(e)) from None
    finally:
        restore_selection(context.view_layer, kept)
    action = actions[0]
    mark_result(action, path)
    obj.animation_data.action = before
    return action


def results_armatures(context, settings):
    """Every results armature in the scene (the ASF one and one per BVH skeleton), not the user's
    copies of them."""
    return [o for o in context.scene.objects if is_results_armature(settings, o)]


def clear_tracks(obj):
    adt = obj.animation_data
    if adt is None:
        return
    for track in list(adt.nla_tracks):
        adt.nla_tracks.remove(track)


def place_strip(obj, action, name, frame, a_start, a_end, mute=True, prev=None):
    """A new track holding ``action`` cut to action frames a_start..a_end, starting at ``frame``."""
    adt = obj.animation_data or obj.animation_data_create()
    track = adt.nla_tracks.new(prev=prev)
    name = ac.id_name(name, ac.NLA_NAME_BYTES)
    track.name = name
    strip = _new_strip(track, action, name, frame, a_start, a_end)
    track.mute = mute
    return track, strip


def _new_strip(track, action, name, frame, a_start, a_end):
    strip = track.strips.new(name, int(round(frame)), action)
    slot = ac.action_slot(action)
    if slot is not None and strip.action_slot != slot:
        strip.action_slot = slot
    strip.action_frame_start = float(a_start)
    strip.action_frame_end = float(a_end)
    strip.frame_start = float(frame)  # keep the start where asked (the length follows the range)
    strip.extrapolation = "NOTHING"
    strip.blend_type = "REPLACE"
    return strip


def at_scene_rate(context, settings, index):
    """(results armature, track, strip) of result ``index`` with its strip keyed at the scene's
    frame rate now. A result placed at another rate (the scene's rate was changed after the search)
    gets its clip's action at this rate (imported once per rate), over the same matched seconds, so
    Preview and Splice play it in the clip's own time. SceneError when the clip cannot be imported
    again (its file changed since or is gone: search again)."""
    obj, track, strip = result_track(settings, index)
    old_action = strip.action
    old = float(old_action.get("frame_rate", 0) or 0)
    fps = scene_fps(context.scene)
    if old <= 0 or abs(old - fps) < 1e-6:
        return obj, track, strip
    item = settings.results[index]
    path = old_action.get("source_path", "") or item.path
    stamp = file_stamp(path)
    if not stamp or old_action.get(SOURCE_STAMP) != stamp:
        raise SceneError(f"{item.clip} was placed at {old:g} frames/s and its file has changed since: "
                         f"search again to get it at the scene's {fps:g} frames/s")
    leave_tweak_mode(obj)
    action = import_result_action(context, obj, path)
    rate = float(action.get("frame_rate", 0) or 0) or fps

    def frame_of(a):  # the action frame, at the new rate, of the same time in the clip
        return first_key(action) + (a - first_key(old_action)) / old * rate

    a0, a1 = frame_of(strip.action_frame_start), frame_of(strip.action_frame_end)
    a1 = min(a1, float(action.frame_range[1]))
    if a1 <= a0:
        a1 = a0 + 1.0
    name, frame, mute = strip.name, strip.frame_start, strip.mute
    track.strips.remove(strip)
    strip = _new_strip(track, action, name, frame, a0, a1)
    strip.mute = mute
    item.action_name = action.name
    return obj, track, strip


def matched_range(action, start, end, whole=False):
    """(action start, action end) of source frames start..end (the whole action when not localised)."""
    n = int(action.get("source_frames", 0) or 0)
    if whole or not start or not end:
        start, end = 1, n or None
    a0 = action_frame(action, start)
    if end is None:
        a1 = float(action.frame_range[1])
    else:
        a1 = action_frame(action, end)
    if a1 <= a0:
        a1 = a0 + 1.0
    return a0, a1


def populate(context, settings, matches, query_frame, whole=False, labels=None):
    """Fill ``settings.results`` and the results armature's NLA from ranked matches.

    Tracks are stacked so rank 1 is the top track in the NLA editor. Returns (results armature,
    [warning lines]); results whose clip cannot be imported stay in the list without a track
    (their warning says why)."""
    for other in results_armatures(context, settings):
        leave_tweak_mode(other)   # a result strip the user tweaks (Tab): the action is read-only then
    preview_state.stop_preview(context, settings)
    warnings, placed, obj = [], [], None
    # every result is imported before the list and the tracks change: until then the scene has only
    # gained objects and actions, which a failure removes again (the scene is left as it was)
    objects, actions, results_object = set(bpy.data.objects), set(bpy.data.actions), settings.results_object
    try:
        if matches:
            try:
                obj, _ = results_armature(context, settings, matches[0].path)
            except USER_ERRORS as e:
                raise SceneError(f"Cannot import the best result {matches[0].clip}: {e}") from None
        for rank, m in enumerate(matches if obj is not None else (), start=1):
            try:
                target = obj if rank == 1 else results_armature(context, settings, m.path)[0]
                placed.append((rank - 1, target, import_result_action(context, target, m.path)))
            except USER_ERRORS as e:
                warnings.append(f"{m.clip}: not placed on the NLA: {e}")
    except BaseException:
        bvh_blender.remove_new(objects, actions)
        settings.results_object = results_object if is_alive(results_object) else None
        raise
    settings.lock_updates = True
    try:
        settings.results.clear()
        settings.results_index = -1
        if obj is None:
            return settings.results_object, warnings
        for other in results_armatures(context, settings):
            clear_tracks(other)
        adt = obj.animation_data or obj.animation_data_create()
        adt.action = None
        for rank, m in enumerate(matches, start=1):
            item = settings.results.add()
            item.rank = rank
            item.clip = m.clip
            item.path = m.path
            item.score = float(m.score)
            item.match = bool(m.match)
            item.start = int(m.start or 0)
            item.end = int(m.end or 0)
            if labels is not None and m.clip in labels:
                item.description = labels[m.clip].description
                item.classes = ", ".join(labels[m.clip].classes)
        # rows are looked up again by index: adding to a collection moves its items in memory
        for i, target, action in reversed(placed):  # each new track goes on top: rank 1 ends up highest
            item = settings.results[i]
            a0, a1 = matched_range(action, item.start, item.end, whole)
            track, _ = place_strip(target, action, f"{item.rank:02d} {item.clip}", query_frame, a0, a1)
            item.action_name = action.name
            item.track_name = track.name
            item.armature_name = target.name
    finally:
        settings.lock_updates = False
    return obj, warnings


def forget_results(context, settings, delete_armature=True):
    """Empty the list and remove the results tracks (and the results armature, when ours)."""
    preview_state.stop_preview(context, settings)
    settings.lock_updates = True
    try:
        settings.results.clear()
        settings.results_index = -1
    finally:
        settings.lock_updates = False
    for other in results_armatures(context, settings):
        if other != settings.results_object:
            clear_tracks(other)
            if delete_armature:
                data = other.data
                bpy.data.objects.remove(other, do_unlink=True)
                if data is not None and data.users == 0:
                    bpy.data.armatures.remove(data)
    _forget_gone(settings)
    obj = settings.results_object
    if obj is None:
        return
    clear_tracks(obj)
    if delete_armature and obj.get(RESULTS_MARK):
        data = obj.data
        settings.results_object = None
        bpy.data.objects.remove(obj, do_unlink=True)
        if data is not None and data.users == 0:
            bpy.data.armatures.remove(data)


class MOTIONINDEX_OT_clear_results(bpy.types.Operator):
    """Empty the results list and remove the results armature and its tracks"""

    bl_idname = "motion_index.clear_results"
    bl_label = "Clear Results"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        settings = settings_of(context)
        if settings is None or (not len(settings.results) and settings.results_object is None):
            cls.poll_message_set("There are no results")
            return False
        return True

    def execute(self, context):
        settings = context.scene.motion_index
        n = len(settings.results)
        forget_results(context, settings)
        self.report({"INFO"}, f"Cleared {n} result(s)")
        return {"FINISHED"}


class MOTIONINDEX_OT_import_result(ResultOperator, bpy.types.Operator):
    """Import the chosen result's whole clip as a new armature with its action"""

    bl_idname = "motion_index.import_result"
    bl_label = "Import Result"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from .importer import import_clips
        settings = context.scene.motion_index
        index = self.chosen(settings)
        if index is None:
            return {"CANCELLED"}
        item = settings.results[index]
        try:
            if is_bvh(item.path):
                obj, action, _ = bvh_blender.import_bvh(context, item.path)
                obj.name, actions = item.clip, [action]
            else:
                obj, actions = import_clips(context, own_asf(item.path), [item.path], name=item.clip)
        except Exception as e:
            return report_error(self, e, f"Cannot import {item.clip}: ")
        self.report({"INFO"}, f"Imported {item.clip} as {obj.name} with action {actions[0].name}")
        return {"FINISHED"}


CLASSES = (MOTIONINDEX_OT_clear_results, MOTIONINDEX_OT_import_result)
