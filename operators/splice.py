"""Splice a result onto an armature's NLA: the matched segment as a new strip at the current frame.

The strip goes on a new track above the existing ones (nothing is overwritten), with blend in/out
and REPLACE or COMBINE. A body-part splice uses a derived action holding only that part's F-curves
(NLA has no bone masks; a strip overrides only the channels its action has), e.g. the upper body
of a punch over a walk. Root alignment moves and turns the derived action's root so the segment
starts where the strip before it ends. An active action is pushed down onto its own track first
(an active action is evaluated above every track and would hide the splice). One undo step.
"""

import math

import bpy

from ..indexers.body_parts import PARTS
from . import anim_compat as ac
from . import bvh_blender
from . import root_motion
from . import preview_state
from .results_nla import RESULT_MARK, at_scene_rate, place_strip
from .importer import MAX_FRAME
from .results_shared import ResultOperator, refuse_tweak_mode, result_track
from .state import SceneError, report_error

SPLICE_MARK = "motion_index_splice"


def target_armature(context, settings):
    obj = settings.splice_target or context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise SceneError("Choose the armature to splice onto (Target, or make it active)")
    if obj == settings.results_object:
        raise SceneError("The target is the results armature: choose the armature you animate")
    if obj.library is not None:   # its NLA would change in memory only: saving keeps the library's
        raise SceneError(f"{obj.name!r} is linked from {obj.library.filepath}: a splice onto it would be lost on "
                         "save; make it a library override (Object > Library Override > Make) and splice onto that")
    return obj


def same_skeleton(source_obj, target, clip):
    """The scale from ``source_obj``'s armature units to ``target``'s (1.0 but for an armature of the
    same file imported at another Scale); SceneError unless ``target`` has the skeleton of the
    result's armature: a BVH result splices only onto an armature of the same BVH skeleton (same
    joints and offsets: its keys are relative to that skeleton's rest bones), made by us or by
    Blender's BVH importer from a file of that skeleton; an ASF/AMC result only onto an ASF-built
    armature."""
    src, dst = bvh_blender.armature_signature(source_obj), bvh_blender.armature_signature(target)
    if src and src == dst:
        return 1.0
    if src and dst:
        raise SceneError(f"{clip} is a BVH clip of another skeleton than {target.name!r} (different joints or "
                         "offsets): splice needs the same skeleton; use Import Result to get it on its own armature")
    if src and (target.get("asf_path") or "motion_index_skeleton" in target.data):
        raise SceneError(f"{clip} is a BVH clip and {target.name!r} is an ASF armature: splice needs the same "
                         "skeleton (an armature imported from a BVH file with the same joints)")
    if src:   # e.g. made by File > Import > BVH: compared bone by bone
        scale, reason = bvh_blender.rest_scale(source_obj, target)
        if scale is None:
            raise SceneError(f"{clip} is a BVH clip and {target.name!r} is not an armature of its skeleton ({reason}): "
                             "splice needs the same skeleton; use Import Result to get it on its own armature")
        return scale
    if dst:
        raise SceneError(f"{clip} is an ASF/AMC clip and {target.name!r} is a BVH armature: splice needs the same "
                         "skeleton (an armature imported from ASF)")
    if "motion_index_skeleton" not in target.data:   # made by Blender's BVH importer or by hand: its
        # bones have other rest axes, so the keys of an ASF bone would turn them wrongly
        raise SceneError(f"{clip} is an ASF/AMC clip and {target.name!r} was not imported from an ASF file: "
                         "splice needs an armature of the Acclaim importer (File > Import > Acclaim)")
    return 1.0


def scale_locations(action, k):
    """Multiply every location key (values and handles) by ``k``: the keys of a skeleton for the
    same skeleton ``k`` times as large."""
    for fc in ac.fcurves(action):
        if not fc.data_path.endswith(".location"):
            continue
        for point in fc.keyframe_points:
            for attr in ("co", "handle_left", "handle_right"):
                v = getattr(point, attr)
                setattr(point, attr, (v[0], v[1] * k))
        fc.update()


def part_bones(part, obj=None):
    """The bone names of a body part on ``obj``: CMU bone names, or for a BVH armature its bones
    mapped (through the name table) to the part's CMU joints, with the unmapped bones below them."""
    if part in (None, "", "all"):
        return None
    if part not in PARTS:
        raise SceneError(f"Unknown body part {part!r}; parts: {', '.join(PARTS)}")
    names = set(PARTS[part])
    if obj is None or not bvh_blender.armature_signature(obj):
        return names
    return {b for b, joint in bvh_blender.canonical_bones(obj).items() if joint in names}


def derived_action(source, part, name, obj=None):
    """A copy of ``source`` keeping only the F-curves of ``part``'s bones on ``obj`` (all when part
    is None)."""
    bones = part_bones(part, obj)
    action = source.copy()
    action.name = ac.id_name(name)
    for key in (RESULT_MARK,):
        if key in action:
            del action[key]
    action[SPLICE_MARK] = True
    kept = 0
    bag = ac.channelbag(action)
    if bag is not None:
        for fc in list(bag.fcurves):
            bone = root_motion.bone_of(fc.data_path)
            if bones is not None and bone not in bones:
                bag.fcurves.remove(fc)
            else:
                kept += 1
    if not kept:
        bpy.data.actions.remove(action)
        raise SceneError(f"{source.name!r} has no channels for the {part} bones")
    return action


def _strip_action_frame(strip, frame):
    """The action frame a strip plays at scene ``frame`` (scale and repeat taken into account)."""
    span = strip.action_frame_end - strip.action_frame_start
    t = (frame - strip.frame_start) / (strip.scale or 1.0)
    if span > 0 and strip.repeat > 1 and frame < strip.frame_end:
        t = math.fmod(t, span)
    return strip.action_frame_start + min(max(t, 0.0), span)


def previous_strip(obj, frame):
    """(strip, scene frame) where the motion before ``frame`` is: the strip playing at ``frame``,
    else the one ending last before it; only unmuted strips whose action moves the root."""
    adt = obj.animation_data
    best = None
    for track in (adt.nla_tracks if adt else ()):
        if track.mute:
            continue
        for s in track.strips:
            if s.mute or s.action is None or not root_motion.has_root_motion(obj, s.action, s.action_slot):
                continue
            if s.frame_start <= frame <= s.frame_end:
                return s, float(frame)
            if s.frame_end < frame and (best is None or s.frame_end > best[1]):
                best = (s, float(s.frame_end))
    return best if best else (None, None)


def align_root(obj, action, a_start, frame):
    """Move and turn ``action``'s root so its pose at ``a_start`` continues the previous strip.
    Returns a sentence saying what was done (or why not)."""
    if not root_motion.has_root_motion(obj, action):
        return "root not aligned: the spliced channels do not include the root"
    strip, at = previous_strip(obj, frame)
    if strip is None:
        return "root not aligned: no strip before this frame"
    af = _strip_action_frame(strip, at)
    p_t, yaw_t = root_motion.root_pose(obj, strip.action, [af], strip.action_slot)
    p_s, yaw_s = root_motion.root_pose(obj, action, [a_start])
    turn = float(yaw_t[0] - yaw_s[0])
    turn = math.atan2(math.sin(turn), math.cos(turn))
    offset = p_t[0] - p_s[0]
    offset[2] = 0.0  # keep the segment's own height
    root_motion.transform_root(obj, action, turn, p_s[0], offset)
    return (f"root aligned to {strip.name!r} at frame {at:g} "
            f"(moved {math.hypot(offset[0], offset[1]):.2f} m, turned {math.degrees(turn):.0f} deg)")


def push_down(obj):
    """Put the active action on its own NLA track (above the others), as Blender's Push Down does."""
    adt = obj.animation_data
    action = adt.action if adt else None
    if action is None:
        return None
    slot = adt.action_slot
    top = adt.nla_tracks[-1] if len(adt.nla_tracks) else None
    track = adt.nla_tracks.new(prev=top)
    track.name = ac.id_name(action.name, ac.NLA_NAME_BYTES)
    lo, _ = action.frame_range
    strip = track.strips.new(track.name, int(round(lo)), action)
    if slot is not None and strip.action_slot != slot:
        strip.action_slot = slot
    adt.action = None
    return track


def splice(context, settings, index, frame=None):
    """Do the splice; returns (track, strip, sentence). Raises SceneError before changing anything."""
    source_obj, _, source_strip = result_track(settings, index)
    item = settings.results[index]
    target = target_armature(context, settings)
    source = source_strip.action
    bones = {root_motion.bone_of(fc.data_path) for fc in ac.fcurves(source)}
    bones.discard(None)
    scale = same_skeleton(source_obj, target, item.clip)
    if not bones & set(target.data.bones.keys()):
        raise SceneError(f"{target.name!r} has none of the bones {source.name!r} animates")
    part = settings.splice_part
    part_bones(part)  # validate before changing anything
    refuse_tweak_mode(target, "splice onto it")
    # the checks passed: a preview running puts the scene back first (a refused splice leaves it on)
    preview_state.stop_preview(context, settings)
    # a result placed at another rate than the scene's now is placed again at this rate (after the
    # checks above: this may import its clip again), so the splice plays in the clip's own time
    source_obj, _, source_strip = at_scene_rate(context, settings, index)
    source = source_strip.action
    frame = context.scene.frame_current if frame is None else frame
    a0, a1 = source_strip.action_frame_start, source_strip.action_frame_end
    if frame + (a1 - a0) > MAX_FRAME or frame < -MAX_FRAME:
        raise SceneError(f"a strip at frame {frame:.0f} would end at frame {frame + a1 - a0:.0f}, past Blender's last "
                         f"frame {MAX_FRAME}: splice at an earlier frame")
    notes = []
    rescale = abs(scale - 1.0) > 1e-6
    if part != "all" or settings.align_root or rescale:
        tag = part if part != "all" else ("aligned" if settings.align_root else f"x{scale:g}")
        action = derived_action(source, None if part == "all" else part, f"{source.name} {tag}", source_obj)
        if rescale:
            scale_locations(action, scale)
            notes.append(f"locations scaled by {scale:g} to {target.name!r}'s size")
    else:
        action = source
    adt = target.animation_data or target.animation_data_create()
    pushed = push_down(target)
    if pushed is not None:
        notes.append(f"active action pushed down to track {pushed.name!r}")
    if settings.align_root and action is not source:
        notes.append(align_root(target, action, a0, frame))
    top = adt.nla_tracks[-1] if len(adt.nla_tracks) else None
    name = f"{item.clip} {item.start}-{item.end}" if item.end else item.clip
    track, strip = place_strip(target, action, name, frame, a0, a1, mute=False, prev=top)
    strip.blend_type = settings.blend_type
    strip.use_auto_blend = False
    length = strip.frame_end - strip.frame_start
    bi = min(settings.blend_in, length / 2)
    bo = min(settings.blend_out, length / 2)
    strip.blend_in = bi
    strip.blend_out = bo
    if part != "all":
        notes.append(f"{part} channels only")
    sentence = (f"Spliced {item.clip} frames {item.start}-{item.end} onto {target.name!r} at frame {frame} "
                f"on track {track.name!r} ({settings.blend_type}, blend {bi:g}/{bo:g})")
    if notes:
        sentence += "; " + "; ".join(notes)
    return track, strip, sentence


class MOTIONINDEX_OT_splice(ResultOperator, bpy.types.Operator):
    """Add the chosen result's matched segment to the target armature's NLA at the current frame"""

    bl_idname = "motion_index.splice"
    bl_label = "Splice Result"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        settings = context.scene.motion_index
        target = settings.splice_target or context.active_object
        if target is None or target.type != "ARMATURE":
            cls.poll_message_set("Choose the armature to splice onto")
            return False
        return True

    def execute(self, context):
        settings = context.scene.motion_index
        index = self.chosen(settings)
        if index is None:
            return {"CANCELLED"}
        try:
            _, _, sentence = splice(context, settings, index)
        except Exception as e:
            return report_error(self, e)
        self.report({"INFO"}, sentence)
        return {"FINISHED"}


CLASSES = (MOTIONINDEX_OT_splice,)
