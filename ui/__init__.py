"""The Motion Index panels: settings (scene.motion_index), the results list and the sidebar tabs.

``register()`` also registers the ``motion_index`` command line command; the operators themselves
are registered by ``operators.register()`` (their classes are in ``operators.CLASSES``).
"""

from . import panels, properties, results_list


def register():
    properties.register()
    results_list.register()
    panels.register()
    from ..operators import cli_command
    cli_command.register()


def unregister():
    from ..operators import build_index, cli_command
    build_index.unregister_jobs()
    cli_command.unregister()
    panels.unregister()
    results_list.unregister()
    properties.unregister()
