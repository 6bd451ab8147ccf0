"""Motion Index: import, index and search CMU motion capture in Blender."""


def register():
    from . import operators
    operators.register()
    from . import ui
    ui.register()


def unregister():
    from . import ui
    ui.unregister()
    from . import operators
    operators.unregister()
