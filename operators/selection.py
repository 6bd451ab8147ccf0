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


def layer_objects(view_layer):
    """The objects of ``view_layer`` as a list, taken after the layer is brought up to date.

    After an object is removed, the layer's list still holds an entry for it (seen as None) until
    something syncs the layer, and ``select_set`` does: inside a loop over the layer, that frees
    the entries the loop is walking and Blender crashes. Reading the active object syncs it first.
    """
    view_layer.objects.active
    return [o for o in view_layer.objects if o is not None]


def set_mode(obj, mode):
    """Put the active object ``obj`` in ``mode``. Blender refuses a mode change of an object
    disabled in viewports (the monitor icon: "Cannot edit hidden object"), which an armature in
    Pose mode can be: it is enabled for the change and disabled again, as the user had it."""
    if not obj.hide_viewport:
        bpy.ops.object.mode_set(mode=mode)
        return
    obj.hide_viewport = False
    try:
        bpy.ops.object.mode_set(mode=mode)
    finally:
        obj.hide_viewport = True


def keep_selection(view_layer):
    """(active object, its mode, selected objects) of ``view_layer``."""
    active = view_layer.objects.active
    selected = [o for o in layer_objects(view_layer) if o.select_get()]
    return active, (active.mode if active is not None else None), selected


def restore_selection(view_layer, kept):
    """Select exactly the objects of ``kept`` (:func:`keep_selection`) that still exist, make its
    active object active again and put it back in the Pose or Edit mode it was in."""
    active, mode, selected = kept
    selected = {o.as_pointer() for o in selected if is_alive(o)}
    for o in layer_objects(view_layer):
        o.select_set(o.as_pointer() in selected)
    if not is_alive(active):
        active = None
    try:
        view_layer.objects.active = active
        if active is not None and mode not in (None, "OBJECT") and active.mode != mode:
            set_mode(active, mode)
    except (ReferenceError, RuntimeError, ValueError):
        pass
