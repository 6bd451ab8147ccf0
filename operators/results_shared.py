"""What the results list, preview and splice share: frames between an action and its source
file, the NLA track of a result row, and the base of every operator on one result."""

import bpy

from . import anim_compat as ac
from .selection import is_alive
from .state import SceneError, settings_of

RESULTS_MARK = "motion_index_results"  # custom property on the results armature (a copy keeps it too)


def first_key(action):
    """The action's first keyed frame (the frame of the clip's first source frame)."""
    starts = []
    for fc in ac.fcurves(action):
        if len(fc.keyframe_points):
            starts.append(fc.keyframe_points[0].co[0])
    if starts:
        return float(min(starts))
    return float(action.frame_range[0])


def frames_per_source(action):
    """Action frames per source (AMC) frame: frame_rate / source_frame_rate (1 when not resampled)."""
    rate = float(action.get("frame_rate", 0) or 0)
    src = float(action.get("source_frame_rate", 0) or 0)
    return rate / src if rate > 0 and src > 0 else 1.0


def action_frame(action, source_frame):
    """Action frame of a 1-based source file frame."""
    return first_key(action) + (float(source_frame) - 1.0) * frames_per_source(action)


def source_frame(action, frame):
    """1-based source file frame of an action frame (rounded)."""
    return int(round(1.0 + (float(frame) - first_key(action)) / frames_per_source(action)))



# ---------------------------------------------------------------- result rows

def result_track(settings, index):
    """(results armature, track, strip) of result ``index``; SceneError when it has none."""
    if not (0 <= index < len(settings.results)):
        raise SceneError(f"No result number {index + 1} (there are {len(settings.results)})")
    item = settings.results[index]
    obj = results_armature_of(settings, item)
    if obj is None or obj.animation_data is None:
        raise SceneError("The results armature is gone: search again")
    track = obj.animation_data.nla_tracks.get(item.track_name) if item.track_name else None
    if track is None or not len(track.strips):
        raise SceneError(f"Result {item.clip} has no NLA track (it could not be imported)")
    if track.strips[0].action is None:
        raise SceneError(f"Result {item.clip} has lost its action (deleted?): search again")
    return obj, track, track.strips[0]


def is_results_armature(settings, obj):
    """True for a results armature the add-on made: marked, and the settings' ``results_object`` or
    one of its ``bvh_results_objects``. A copy the user makes of one (Shift+D, ``obj.copy()``) keeps
    the mark and the tracks, but no setting points to it: it is the user's, never cleared or deleted."""
    if obj is None or not is_alive(obj) or obj.type != "ARMATURE" or not obj.get(RESULTS_MARK):
        return False
    if obj == settings.results_object:
        return True
    return any(r.object == obj for r in settings.bvh_results_objects)


def results_armature_of(settings, item):
    """The results armature holding a result row's track: the object of the row's name, else (the
    user renamed it) the results armature that has the row's track; never a copy the user made of
    one (it has the mark and the tracks, but it is the user's); None when there is none."""
    obj = bpy.data.objects.get(item.armature_name) if item.armature_name else settings.results_object
    if not item.track_name or is_results_armature(settings, obj):
        return obj
    for other in [settings.results_object] + [r.object for r in settings.bvh_results_objects]:
        adt = other.animation_data if is_results_armature(settings, other) else None
        if adt is not None and adt.nla_tracks.get(item.track_name) is not None:
            return other
    return None


def leave_tweak_mode(obj):
    """Leave NLA tweak mode on ``obj`` (one of the add-on's results armatures), whose active
    action cannot be changed while a strip is being tweaked."""
    adt = obj.animation_data
    if adt is not None and adt.use_tweak_mode:
        adt.use_tweak_mode = False


def refuse_tweak_mode(obj, what):
    """SceneError when the user's armature ``obj`` is in NLA tweak mode (its action is read-only
    then; leaving the mode is the user's choice)."""
    adt = obj.animation_data
    if adt is not None and adt.use_tweak_mode:
        raise SceneError(f"{obj.name!r} is in NLA tweak mode: leave it (Tab in the NLA editor) to {what}")


class ResultOperator:
    """What every operator on one result shares: the ``index`` option (-1: the list's active
    row), a poll that needs results, and the chosen row."""

    index: bpy.props.IntProperty(name="Result", default=-1, description="Result number (-1: the active one)")

    @classmethod
    def poll(cls, context):
        settings = settings_of(context)
        if settings is None or not len(settings.results):
            cls.poll_message_set("Search first: there are no results")
            return False
        return True

    def chosen(self, settings, default_first=False):
        """The result row to act on, or None (reported) when there is none."""
        index = self.index if self.index >= 0 else settings.results_index
        if index < 0 and default_first and len(settings.results):
            index = 0
        if index >= len(settings.results):
            self.report({"ERROR"}, f"No result number {index + 1} (there are {len(settings.results)})")
            return None
        if index < 0:
            self.report({"ERROR"}, "Choose a result in the list first")
            return None
        return index
