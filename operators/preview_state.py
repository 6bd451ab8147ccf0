"""The scene state a preview changes, and putting it back: written to ``settings.preview_state``
(JSON: preview range, current frame, every results track's mute/solo, the results armature's
matrix) before the first change; :func:`stop_preview` restores exactly that. The armature the
preview moved is ``settings.preview_object``, a pointer that follows a rename and that a copy of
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


def save_state(context, settings, obj):
    scene = context.scene
    adt = obj.animation_data
    state = {
        "use_preview_range": bool(scene.use_preview_range),
        "frame_preview_start": int(scene.frame_preview_start),
        "frame_preview_end": int(scene.frame_preview_end),
        "frame_current": int(scene.frame_current),
        "object": obj.name,
        "matrix": [list(row) for row in obj.matrix_world],
        "tracks": {t.name: [bool(t.mute), bool(t.is_solo)] for t in adt.nla_tracks} if adt else {},
        "pointer": True,   # the armature is settings.preview_object
    }
    settings.preview_state = json.dumps(state)
    settings.preview_object = obj   # found again after a rename, and never a copy of it
    return state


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
    obj = previewed_object(settings, state)
    for marked in [o for o in bpy.data.objects if PREVIEWED in o]:   # older versions' marks, copies' too
        del marked[PREVIEWED]
    if obj is not None:
        adt = obj.animation_data
        if adt is not None:
            tracks = state.get("tracks", {})
            for t in adt.nla_tracks:  # solo first off everywhere, then each track's own flags
                if t.is_solo:
                    t.is_solo = False
            for t in adt.nla_tracks:
                if t.name in tracks:
                    mute, solo = tracks[t.name]
                    t.mute = mute
                    if solo:
                        t.is_solo = True
        from mathutils import Matrix
        obj.matrix_world = Matrix(state["matrix"])
    scene.frame_preview_start = state["frame_preview_start"]
    scene.frame_preview_end = state["frame_preview_end"]
    scene.use_preview_range = state["use_preview_range"]
    scene.frame_set(state["frame_current"])
    settings.preview_state = ""
    settings.preview_object = None
    return True


def stop_preview(context, settings):
    """Stop playback and restore the scene (no-op when not previewing)."""
    if can_play(context) and context.screen.is_animation_playing:
        bpy.ops.screen.animation_cancel(restore_frame=False)
    return restore_state(context, settings)
