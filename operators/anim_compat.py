"""Layered-action helpers that run unchanged on Blender 4.5 and 5.0.

Blender 5.0 removed ``Action.fcurves``; both versions share the layered form used here:
action -> slot, layer -> keyframe strip -> channelbag(slot) -> F-curves. Keys are written in bulk
with ``keyframe_points.add`` + ``foreach_set``, which is two orders of magnitude faster than
``keyframe_insert``.
"""

import numpy as np

SLOT_NAME = "Motion"  # one slot name for every clip, so actions swap between armatures
NLA_NAME_BYTES = 63  # NLA track and strip names, in 4.5 and 5.0 alike
LINEAR = 1  # enum value of 'LINEAR' in FCurve keyframe interpolation


def id_name(name, limit=None):
    """``name`` fitted to Blender's ID name length (63 bytes in 4.5, 255 in 5.0), cut in the
    middle, not at the end: clip names that differ only in their last characters (the trial
    number, usually) stay apart, where Blender would cut both to one prefix."""
    if limit is None:
        import bpy
        limit = 255 if bpy.app.version >= (5, 0, 0) else 63
    limit = max(int(limit), 3)
    name = name.encode("utf-8", "replace").decode("utf-8")   # a lone surrogate (from a file name) as "?"
    raw = name.encode("utf-8")
    if len(raw) <= limit:
        return name
    mark = "~".encode("utf-8")
    keep = limit - len(mark)
    tail = raw[len(raw) - keep // 2:].decode("utf-8", "ignore")
    head = raw[:keep - len(tail.encode("utf-8"))].decode("utf-8", "ignore")
    return head + "~" + tail


def new_action(bpy_data, name, slot_name=SLOT_NAME):
    """A new layered action with one object slot, one layer and one keyframe strip, named
    :func:`id_name` of ``name``.

    Returns (action, slot, channelbag).
    """
    action = bpy_data.actions.new(id_name(name))
    slot = action.slots.new('OBJECT', slot_name)
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type='KEYFRAME')
    channelbag = strip.channelbags.new(slot)
    return action, slot, channelbag


def action_slot(action, slot=None):
    """The given slot, else the action's first object slot (None when it has none)."""
    if slot is not None:
        return slot
    for s in action.slots:
        if s.target_id_type in ('OBJECT', 'UNSPECIFIED'):
            return s
    return None


def channelbag(action, slot=None):
    """The channelbag holding ``slot``'s F-curves in the action's first keyframe strip, or None."""
    slot = action_slot(action, slot)
    if slot is None:
        return None
    for layer in action.layers:
        for strip in layer.strips:
            if strip.type == 'KEYFRAME':
                bag = strip.channelbag(slot)
                if bag is not None:
                    return bag
    return None


def fcurves(action, slot=None):
    """All F-curves of ``slot`` (default: the first object slot); [] when there are none."""
    bag = channelbag(action, slot)
    return list(bag.fcurves) if bag is not None else []


def ensure_group(bag, name):
    """The channel group ``name`` of a channelbag (created on first use)."""
    group = bag.groups.get(name)
    return group if group is not None else bag.groups.new(name)


def add_fcurve(bag, data_path, index, frames, values, group=None):
    """An F-curve with one linear key per (frame, value), written with foreach_set."""
    fc = bag.fcurves.new(data_path, index=index)
    if group is not None:
        fc.group = group  # works on 4.5 and 5.0 (5.0 also has fcurves.new(group_name=...))
    n = len(frames)
    points = fc.keyframe_points
    points.add(n)
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = values
    points.foreach_set("co", co.ravel())
    points.foreach_set("interpolation", np.full(n, LINEAR, dtype=np.int32))
    fc.update()
    return fc


def find_fcurve(curves, data_path, index):
    """The F-curve with this data path and array index from a list, or None."""
    for fc in curves:
        if fc.data_path == data_path and fc.array_index == index:
            return fc
    return None


def sample_fcurve(fc, frames):
    """Values of ``fc`` at ``frames`` (float array).

    Linear keys without modifiers are interpolated with numpy (identical to Blender between
    keys and constant outside, as Blender extrapolates by default); anything else is evaluated
    by Blender frame by frame.
    """
    frames = np.asarray(frames, dtype=np.float64)
    points = fc.keyframe_points
    n = len(points)
    if n == 0:
        return np.full(len(frames), 0.0)
    interp = np.empty(n, dtype=np.int32)
    points.foreach_get("interpolation", interp)
    simple = (not fc.modifiers and np.all(interp == LINEAR) and fc.extrapolation == 'CONSTANT'
              and not fc.mute)
    if simple:
        co = np.empty(2 * n, dtype=np.float32)
        points.foreach_get("co", co)
        co = co.reshape(n, 2).astype(np.float64)
        return np.interp(frames, co[:, 0], co[:, 1])
    return np.array([fc.evaluate(float(f)) for f in frames], dtype=np.float64)


def assign_action(obj, action, slot=None):
    """Make ``action`` (with ``slot``, default its first) the object's active action."""
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    slot = action_slot(action, slot)
    if slot is not None and adt.action_slot != slot:
        adt.action_slot = slot
    return adt


def park_on_nla(obj, action, start, slot=None, mute=True):
    """Put ``action`` on its own new NLA track (muted by default) starting at ``start``."""
    adt = obj.animation_data or obj.animation_data_create()
    track = adt.nla_tracks.new()
    track.name = id_name(action.name, NLA_NAME_BYTES)
    strip = track.strips.new(track.name, int(start), action)
    slot = action_slot(action, slot)
    if slot is not None and strip.action_slot != slot:
        strip.action_slot = slot
    track.mute = mute
    return track, strip
