"""``blender -b -c motion_index index|search|evaluate ...``: the same code as ``python -m motion_index``.

Registered with ``bpy.utils.register_cli_command`` (Blender 4.2+); skipped quietly where absent.
"""

import bpy

COMMAND = "motion_index"
_handle = None


def run(argv):
    """The command's entry point: hands the arguments to ``cli.main`` and returns its exit code."""
    from .. import cli
    from .build_index import cache_base
    try:
        code = cli.main(list(argv), cache_base=cache_base())  # the panel's cache, not ~/.cache
    except SystemExit as e:  # argparse exits on --help and on bad arguments
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return int(code or 0)


def register():
    global _handle
    if _handle is None and hasattr(bpy.utils, "register_cli_command"):
        _handle = bpy.utils.register_cli_command(COMMAND, run)


def unregister():
    global _handle
    if _handle is not None and hasattr(bpy.utils, "unregister_cli_command"):
        bpy.utils.unregister_cli_command(_handle)
    _handle = None
