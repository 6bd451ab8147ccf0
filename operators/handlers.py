"""Application handlers that keep the settings true when Blender replaces the file's data under
them: after undo and redo the index state is read again from the cache (build_index.after_undo),
and after File > Open a file saved by an older version gets its BVH results armatures listed in
the settings (results_nla.adopt_old_results)."""

import bpy
from bpy.app.handlers import persistent

from . import build_index, results_nla


@persistent
def _after_undo(*_args):
    scene = getattr(bpy.context, "scene", None)
    if scene is not None:
        build_index.after_undo(scene)


@persistent
def _after_load(*_args):
    for scene in list(bpy.data.scenes):
        results_nla.adopt_old_results(scene)


HANDLERS = ((bpy.app.handlers.undo_post, _after_undo), (bpy.app.handlers.redo_post, _after_undo),
            (bpy.app.handlers.load_post, _after_load))


def register():
    for handlers, fn in HANDLERS:
        if fn not in handlers:
            handlers.append(fn)


def unregister():
    for handlers, fn in HANDLERS:
        while fn in handlers:
            handlers.remove(fn)
