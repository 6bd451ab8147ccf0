"""Blender operators. Other modules add their classes to CLASSES (registered in order)."""

import bpy

from . import handlers, import_op
from . import build_index, preview, results_nla, search, splice  # Motion Index panel operators (blender-ui)

CLASSES = import_op.CLASSES
CLASSES += build_index.CLASSES + search.CLASSES + results_nla.CLASSES + preview.CLASSES + splice.CLASSES


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    import_op.register_menu()
    handlers.register()


def unregister():
    handlers.unregister()
    import_op.unregister_menu()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
