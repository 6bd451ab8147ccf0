"""How big a skeleton is, and the Auto scale: the unit that makes a file's figure person-sized.

The CMU convention reads a numeric ``:units length L`` as 1/L inch per file unit. Files of other
tools use other conventions (a NaturalMotion endorphin export says ``length 0.01`` and writes metres),
so the declared reading can give a 4 m or a 4 cm figure. Auto keeps the declared reading whenever it
gives a figure between 0.3 m and 3 m, and otherwise takes the common unit (m, cm, mm, in) whose figure
is nearest 1.7 m in ratio; when none is in range it keeps the declared reading (and says so).
"""

import numpy as np

from .asf import LENGTH_UNITS

MIN_HEIGHT_M = 0.3
MAX_HEIGHT_M = 3.0
TYPICAL_HEIGHT_M = 1.7


def rest_points(skeleton):
    """Rest-pose joint positions (root first) in file units, Y-up: root position + chained bones."""
    index = {"root": 0}
    points = [np.asarray(skeleton.root_position, dtype=np.float64)]
    for b in skeleton.bones:  # parents come before children
        parent = points[index.get(b.parent, 0)]
        index[b.name] = len(points)
        points.append(parent + b.length * np.asarray(b.direction, dtype=np.float64))
    return np.array(points)


def rest_height(skeleton):
    """The figure's size in file units: the largest extent of its rest pose along X, Y or Z (the
    standing height of a figure in T- or A-pose, whichever axis is up; arm span is about equal)."""
    points = rest_points(skeleton)
    return float(np.max(points.max(axis=0) - points.min(axis=0)))


def person_sized(height_m):
    return MIN_HEIGHT_M <= height_m <= MAX_HEIGHT_M


def auto_scale(skeleton):
    """(meters per file unit, what it reads the file as) for the Auto scale."""
    declared = skeleton.meters_per_unit
    own = f"its own units ({skeleton.units_text})"
    height = rest_height(skeleton)
    if height <= 0 or person_sized(height * declared):
        return declared, own
    fits = [(abs(np.log(height * m / TYPICAL_HEIGHT_M)), unit, m) for unit, m in LENGTH_UNITS.items()
            if person_sized(height * m)]
    if not fits:
        return declared, own
    _, unit, m = min(fits)
    return m, {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches"}[unit]


def size_warning(skeleton, scale, option):
    """A warning when ``scale`` (meters per file unit) makes the figure shorter than 0.3 m or taller
    than 3 m, naming the measured height and the Scale option that gave it; else None."""
    size = rest_height(skeleton)
    height = size * float(scale)
    if size <= 0 or person_sized(height):
        return None
    auto, reading = auto_scale(skeleton)
    if person_sized(size * auto) and abs(auto - float(scale)) > 1e-12 * auto:
        hint = f"Scale 'Auto' reads it in {reading} ({size * auto:.3g} m tall)"
    else:
        hint = "no common unit (m, cm, mm, in) makes it person-sized: set Scale to 'Custom'"
    return (f"{skeleton.path}: skeleton {skeleton.subject!r} is {height:.3g} m tall at Scale {option!r} "
            f"(outside {MIN_HEIGHT_M:g}-{MAX_HEIGHT_M:g} m; file {skeleton.units_text}); {hint}")
