"""What ui/ and operators/ share on the Blender side: the scene's settings, the technique parameter
groups the panel registers, and the one way operators report errors.

ui/ imports this module; this module imports neither ui/ nor another operator module, so the two
layers have no import cycle.
"""

import traceback

from ..io_amc.errors import MotionIndexError


class SceneError(MotionIndexError):
    """Something the user must change in the scene or the settings first (one clear sentence)."""


# The user's errors: the project's error family, and the file system's (missing, unreadable files).
USER_ERRORS = (MotionIndexError, OSError)


def settings_of(context):
    """``scene.motion_index`` of the context's scene, or None before the panel is registered."""
    return getattr(context.scene, "motion_index", None)


PARAM_GROUPS = {}  # technique name -> the PropertyGroup class ui.properties made for its parameters


def technique_params(settings, name=None):
    """The parameter values set in the panel for a technique, as keyword arguments."""
    name = name or settings.technique
    group = getattr(settings, "params_" + name, None)
    cls = PARAM_GROUPS.get(name)
    if group is None or cls is None:
        return {}
    return {key: getattr(group, key) for key in cls.__annotations__}


def param_keys(name):
    """The names of a technique's parameters the panel shows."""
    cls = PARAM_GROUPS.get(name)
    return list(cls.__annotations__) if cls else []


def describe(error):
    """One line for the user: a user error's own message; anything else is a bug, said as such,
    with its traceback printed to the console."""
    if isinstance(error, USER_ERRORS):
        return str(error)
    traceback.print_exception(type(error), error, error.__traceback__)
    return f"internal error ({type(error).__name__}: {error}); this is a bug, the traceback is in the console"


def report_error(operator, error, prefix=""):
    """Report an exception raised inside an operator (see :func:`describe`); ``{"CANCELLED"}``."""
    operator.report({"ERROR"}, prefix + describe(error))
    return {"CANCELLED"}
