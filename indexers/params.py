"""Type and range checks of technique parameters, so that a wrong value (a list, a string, a huge
number) is refused with one line naming the technique and the parameter, before it reaches numpy
as a traceback or an allocation of many gigabytes."""

import math
import numbers

from ..io_amc.errors import ParameterError

# kinds a default's type cannot say (its default is None, or it takes two types)
OPTIONAL_INT = "optional int"      # None or a whole number
OPTIONAL_NAMES = "optional names"  # None or a list of names
BOOL_OR_TEXT = "bool or text"      # a word, true/false or None


def _number(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _whole(value):
    return _number(value) and math.isfinite(float(value)) and float(value).is_integer()


def _span(low, high):
    if high == math.inf:
        return f"at least {low:g}"
    return f"from {low:g} to {high:g}"


def check(technique, key, value, default, kind=None, limits=None):
    """``value`` of parameter ``key`` as its ``default``'s type (or ``kind``) and within
    ``limits`` = (low, high), inclusive; else a ParameterError naming ``technique`` and ``key``."""
    def refuse(what):
        raise ParameterError(f"{technique}: {key} must be {what}, not {value!r}")

    if kind == OPTIONAL_NAMES:
        if value is None:
            return
        if isinstance(value, str) or not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            refuse("a list of feature names (or null: all of them)")
        if not value:   # an empty selection compares nothing: every score would be 0
            refuse("at least one feature name (or null: all of them)")
        return
    if kind == BOOL_OR_TEXT:
        if value is not None and not isinstance(value, (bool, str)):
            refuse("a word, true/false or null")
        return
    whole = kind == OPTIONAL_INT or (isinstance(default, numbers.Integral) and not isinstance(default, bool))
    if kind == OPTIONAL_INT and value is None:
        return
    if isinstance(default, bool):
        if not isinstance(value, bool):
            refuse("true or false")
        return
    if isinstance(default, str):
        if not isinstance(value, str):
            refuse("a word")
        return
    if whole or _number(default):
        low, high = limits or (-math.inf, math.inf)
        what = ("a whole number " if whole else "a number ") + _span(low, high)
        if _number(value) and not math.isfinite(float(value)):
            refuse(f"finite: {what}")   # NaN compares false with everything: it would rank silently wrong
        if not _number(value) or (whole and not _whole(value)):
            refuse(what.strip())
        if not low <= float(value) <= high:
            refuse(what)
