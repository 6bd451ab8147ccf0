"""The scene state a preview changes, and putting it back: written to ``settings.preview_state``
(JSON: preview range, current frame, and for each results armature the preview touched its
tracks' mute/solo, active action and matrix) before the first change to it; :func:`stop_preview`
restores exactly that, on every armature (a preview that moves from the AMC results armature to a
BVH one puts the first back at once). The armature the preview first moved is
``settings.preview_object`` (the later ones ``settings.preview_others``), a pointer that follows a rename and that a copy of
the armature (Shift+D, ``obj.copy()``) does not get, so Stop Preview never touches a copy. Apart from
preview.py so that the results' NLA code (results_nla.py) can stop a preview without importing
the preview operators, which place results through it."""

import json

import bpy


# custom property that versions before ``preview_object`` put on the armature a preview moved (a
# copy kept it too); read only for a file saved during such a preview, and removed at its end
PREVIEWED = "motion_index_previewed"


def can_play(context):
    """Whether playback can start here (a window, not background mode)."""
    return not bpy.app.background and getattr(context, "screen", None) is not None


def armature_state(obj):
    """What a preview changes on one armature: its matrix, active action and tracks' mute/solo."""
    adt = obj.animation_data
    return {
        "matrix": [list(row) for row in obj.matrix_world],
        "tracks": {t.name: [bool(t.mute), bool(t.is_solo)] for t in adt.nla_tracks} if adt else {},
        "action": adt.action.name if adt is not None and adt.action is not None else None,
    }


def save_state(context, settings, obj):
    scene = context.scene
    state = {
        "use_preview_range": bool(scene.use_preview_range),
        "frame_preview_start": int(scene.frame_preview_start),
        "frame_preview_end": int(scene.frame_preview_end),
        "frame_current": int(scene.frame_current),
        "object": obj.name,
        **armature_state(obj),
        "pointer": True,   # the armature is settings.preview_object
        "others": [],      # armatures the preview moved to later, as settings.preview_others
    }
    settings.preview_state = json.dumps(state)
    settings.preview_object = obj   # found again after a rename, and never a copy of it
    settings.preview_others.clear()
    return state


def touch(context, settings, obj):
    """Before a preview changes ``obj``: record the scene (first preview) or, for a preview that
    moves to another results armature (AMC then BVH results), that armature's own state; every
    other armature the preview touched is put back as it was."""
    if not settings.preview_state:
        save_state(context, settings, obj)
        return
    state = json.loads(settings.preview_state)
    first = previewed_object(settings, state)
    others = state.setdefault("others", [])
    if obj != first and not any(r.object == obj for r in settings.preview_others):
        others.append(armature_state(obj))
        settings.preview_others.add().object = obj
        settings.preview_state = json.dumps(state)
    for other, saved in touched(settings, state):
        if other != obj:
            put_back(other, saved)


def touched(settings, state):
    """(armature, recorded state) of every armature the preview touched that still exists."""
    out = [(previewed_object(settings, state), state)]
    out += [(r.object, saved) for r, saved in zip(settings.preview_others, state.get("others", []))]
    return [(o, saved) for o, saved in out if o is not None]


def put_back(obj, saved):
    """Restore one armature's tracks' mute/solo, active action and matrix as recorded."""
    adt = obj.animation_data
    if adt is not None:
        tracks = saved.get("tracks", {})
        for t in adt.nla_tracks:  # solo first off everywhere, then each track's own flags
            if t.is_solo:
                t.is_solo = False
        for t in adt.nla_tracks:
            if t.name in tracks:
                mute, solo = tracks[t.name]
                t.mute = mute
                if solo:
                    t.is_solo = True
        if "action" in saved and not adt.use_tweak_mode:
            name = saved["action"]
            action = bpy.data.actions.get(name) if name else None
            if adt.action != action and (action is not None or name is None):
                adt.action = action
    from mathutils import Matrix
    obj.matrix_world = Matrix(saved["matrix"])


def previewed_object(settings, state):
    """The armature the preview moved: ``settings.preview_object`` (None when it was deleted), or
    for a preview saved by an older version the object of the recorded name, else the one marked."""
    if state.get("pointer"):
        return settings.preview_object
    obj = bpy.data.objects.get(state.get("object", ""))
    if obj is None or not obj.get(PREVIEWED):
        obj = next((o for o in bpy.data.objects if o.get(PREVIEWED)), obj)
    return obj


def restore_state(context, settings):
    """Put back what :func:`save_state` recorded; returns False when nothing was recorded."""
    if not settings.preview_state:
        return False
    state = json.loads(settings.preview_state)
    scene = context.scene
    armatures = touched(settings, state)   # before the marks an older version's state is found by go
    for marked in [o for o in bpy.data.objects if PREVIEWED in o]:   # older versions' marks, copies' too
        del marked[PREVIEWED]
    for other, saved in armatures:
        put_back(other, saved)
    scene.frame_preview_start = state["frame_preview_start"]
    scene.frame_preview_end = state["frame_preview_end"]
    scene.use_preview_range = state["use_preview_range"]
    scene.frame_set(state["frame_current"])
    settings.preview_state = ""
    settings.preview_object = None
    settings.preview_others.clear()
    return True


def stop_preview(context, settings):
    """Stop playback and restore the scene (no-op when not previewing)."""
    if can_play(context) and context.screen.is_animation_playing:
        bpy.ops.screen.animation_cancel(restore_frame=False)
    return restore_state(context, settings)
