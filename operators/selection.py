"""The user's selection around an operation that changes it (an import, a result's armature):
the active object, its mode and the selected objects, and putting them back."""

import bpy


def is_alive(obj):
    """False for an object removed from the file (its Python reference is stale)."""
    if obj is None:
        return False
    try:
        obj.name
    except ReferenceError:
        return False
    return True


def keep_selection(view_layer):
    """(active object, its mode, selected objects) of ``view_layer``."""
    active = view_layer.objects.active
    # an object removed a moment ago (an import's temporary armature) is None here until the
    # view layer is synced again
    selected = [o for o in view_layer.objects if o is not None and o.select_get()]
    return active, (active.mode if active is not None else None), selected


def restore_selection(view_layer, kept):
    """Select exactly the objects of ``kept`` (:func:`keep_selection`) that still exist, make its
    active object active again and put it back in the Pose or Edit mode it was in."""
    active, mode, selected = kept
    selected = {o.as_pointer() for o in selected if is_alive(o)}
    for o in view_layer.objects:
        if o is not None:
            o.select_set(o.as_pointer() in selected)
    if not is_alive(active):
        active = None
    try:
        view_layer.objects.active = active
        if active is not None and mode not in (None, "OBJECT") and active.mode != mode:
            bpy.ops.object.mode_set(mode=mode)
    except (ReferenceError, RuntimeError, ValueError):
        pass
