"""Preview a result: solo its track, set the preview range to the matched segment and play it.

Before the first change the scene's state is written to ``settings.preview_state`` (JSON: preview
range, current frame, and of each results armature the preview touches its tracks' mute/solo,
active action and matrix), and Stop Preview puts exactly that back. Optionally the results
armature is moved and turned so the result's root starts where the query's root starts, facing the
same way.
"""

import math

import bpy
import numpy as np

from . import root_motion
from .preview_state import can_play, stop_preview, touch
from .results_nla import at_scene_rate
from .results_shared import ResultOperator, leave_tweak_mode
from .state import report_error, settings_of


def _query_pose(settings):
    if not settings.query_has_root:
        return None
    return np.array(settings.query_root, dtype=np.float64), float(settings.query_heading)


def align_to_query(settings, obj, strip):
    """Move and turn the results armature so the strip's first root pose sits on the query's."""
    query = _query_pose(settings)
    if query is None or strip.action is None:
        return False
    q_pos, q_yaw = query
    pos, yaw = root_motion.root_pose(obj, strip.action, [strip.action_frame_start], strip.action_slot)
    turn = q_yaw - float(yaw[0])
    rz = root_motion.yaw_matrix(turn)
    p = rz @ pos[0]
    from mathutils import Matrix
    m = np.eye(4)
    m[:3, :3] = rz
    m[0, 3] = q_pos[0] - p[0]
    m[1, 3] = q_pos[1] - p[1]
    m[2, 3] = 0.0
    obj.matrix_world = Matrix(m.tolist())
    return True


def start_preview(context, settings, index, play=True):
    """Solo result ``index``'s track, set the preview range to its strip and (with a window) play
    (a result placed at another frame rate than the scene's now is placed at this one first)."""
    obj, track, strip = at_scene_rate(context, settings, index)
    leave_tweak_mode(obj)   # a result strip being tweaked (Tab): the active action is read-only then
    touch(context, settings, obj)   # records it, and puts back another armature previewed before
    adt = obj.animation_data
    adt.action = None
    for t in adt.nla_tracks:
        t.mute = t != track
    track.is_solo = True
    scene = context.scene
    start = int(math.floor(strip.frame_start))
    end = max(int(math.ceil(strip.frame_end)), start + 1)
    scene.use_preview_range = True
    scene.frame_preview_start = start
    scene.frame_preview_end = end
    if settings.align_preview:
        align_to_query(settings, obj, strip)
    scene.frame_set(start)
    playing = False
    if play and can_play(context):
        try:
            if not context.screen.is_animation_playing:
                bpy.ops.screen.animation_play()
            playing = True
        except RuntimeError as e:  # e.g. called where the screen cannot play
            print(f"Motion Index: cannot play: {e}")
    return obj, track, strip, playing


class MOTIONINDEX_OT_preview(ResultOperator, bpy.types.Operator):
    """Play the chosen result: solo its track over the matched frames (Stop Preview puts things back)"""

    bl_idname = "motion_index.preview"
    bl_label = "Preview Result"
    bl_options = {"REGISTER", "UNDO"}  # it changes the scene: range, frame, tracks, placement

    def execute(self, context):
        settings = context.scene.motion_index
        index = self.chosen(settings, default_first=True)
        if index is None:
            return {"CANCELLED"}
        try:
            _, _, strip, playing = start_preview(context, settings, index)
        except Exception as e:
            return report_error(self, e)
        item = settings.results[index]
        if settings.results_index != index:
            settings.lock_updates = True
            settings.results_index = index
            settings.lock_updates = False
        self.report({"INFO"}, f"Previewing {item.clip} frames {item.start}-{item.end} "
                              f"(scene {int(strip.frame_start)}-{int(math.ceil(strip.frame_end))})"
                              + ("" if playing else "; not playing: no window"))
        return {"FINISHED"}


class MOTIONINDEX_OT_stop_preview(bpy.types.Operator):
    """Stop the preview and put the scene back as it was (range, frame, tracks, armature placement)"""

    bl_idname = "motion_index.stop_preview"
    bl_label = "Stop Preview"
    bl_options = {"REGISTER", "UNDO"}  # it changes the scene: range, frame, tracks, placement

    @classmethod
    def poll(cls, context):
        settings = settings_of(context)
        if settings is None or not settings.preview_state:
            cls.poll_message_set("No preview is running")
            return False
        return True

    def execute(self, context):
        if not stop_preview(context, context.scene.motion_index):
            self.report({"WARNING"}, "No preview was running")
            return {"CANCELLED"}
        self.report({"INFO"}, "Preview stopped; scene restored")
        return {"FINISHED"}


CLASSES = (MOTIONINDEX_OT_preview, MOTIONINDEX_OT_stop_preview)
