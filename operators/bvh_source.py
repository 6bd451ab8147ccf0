"""The library clip an armature made by File > Import > BVH (Blender's own importer) plays.

Such an armature records no source file, so Find Similar cannot leave the query's own clip out by
path. A library BVH clip is taken for its source only when its file's motion is the armature's:
the candidates are the BVH clips named as the action or the object (the importer names both after
the file) and, failing that, a few BVH clips of the same frame count; each is read and its
canonical positions over every file frame compared with the armature's, read back at the scale
the armature's rest bones give against the file's offsets, within 1 mm.
"""

import os
import re

import numpy as np

from ..indexers.library.index import is_bvh
from ..io_amc.bvh import read_bvh
from ..io_amc.bvh_canonical import canonical_motion
from ..io_amc.errors import AcclaimError
from ..io_amc.skeleton import Y_UP_TO_Z_UP as G
from . import anim_compat as ac
from . import bvh_blender

TOLERANCE_M = 1e-3      # canonical positions (meters) of a verified clip differ by less than this
MAX_OTHERS = 8          # clips of the same frame count read when none is named as the armature


def name_stem(name):
    """A Blender datablock name without its ``.001`` suffix."""
    return re.sub(r"\.\d{3,}$", "", name or "")


def key_span(action, slot=None):
    """(first key, last key, most keys on one F-curve) of an action; None without keys."""
    lo, hi, count = None, None, 0
    for fc in ac.fcurves(action, slot):
        n = len(fc.keyframe_points)
        if not n:
            continue
        a, b = fc.keyframe_points[0].co[0], fc.keyframe_points[-1].co[0]
        lo, hi, count = a if lo is None else min(lo, a), b if hi is None else max(hi, b), max(count, n)
    return None if lo is None else (float(lo), float(hi), count)


def candidates(index, obj, action, keys):
    """BVH ClipFiles that may be the armature's file: named as the action or the object, else (at
    most MAX_OTHERS) those the catalogue says have ``keys`` frames."""
    files = [f for f in index.clips().values() if is_bvh(f.path)]
    stems = {name_stem(action.name), name_stem(obj.name)} - {""}
    named = [f for f in files if os.path.splitext(os.path.basename(f.path))[0] in stems]
    if named:
        return named
    rows = index.store.clips()
    same = [f for f in files if getattr(rows.get(f.clip), "frames", 0) == keys]
    return same[:MAX_OTHERS] if len(same) <= MAX_OTHERS else []


def file_scale(obj, bvh):
    """Armature units per file unit: the ratio of the armature's rest bone heads to the file's
    (same bone names and parents), or None when the skeletons differ."""
    bones = obj.data.bones
    if sorted(bones.keys()) != sorted(bvh.names):
        return None
    rest = {}
    for j in bvh.joints:
        base = rest[bvh.joints[j.parent].name] if j.parent >= 0 else np.zeros(3)
        rest[j.name] = base + np.asarray(j.offset, dtype=np.float64)
        parent = bones[j.name].parent
        if (parent.name if parent else None) != (bvh.joints[j.parent].name if j.parent >= 0 else None):
            return None
    f = np.array([G @ rest[n] for n in bvh.names])
    a = np.array([bones[n].head_local for n in bvh.names], dtype=np.float64)
    norm = float((f * f).sum())
    k = float((a * f).sum()) / norm if norm > 0 else 0.0
    if k <= 0 or np.abs(a - k * f).max() > 1e-3 * k * max(np.abs(f).max(), 1e-9):
        return None
    return k


def plays_file(obj, action, slot, path, span):
    """(first key, action frames per file frame) when the armature's action plays the BVH file at
    ``path`` (every file frame within TOLERANCE_M), else None."""
    try:
        bvh = read_bvh(path)
    except (AcclaimError, OSError, ValueError):
        return None
    first, last, count = span
    if count != bvh.frame_count or bvh.frame_count < 2:
        return None
    k = file_scale(obj, bvh)
    if k is None:
        return None
    ratio = (last - first) / (bvh.frame_count - 1)
    if ratio <= 0:
        return None
    frames = first + ratio * np.arange(bvh.frame_count)
    try:
        want = canonical_motion(bvh, drop_tpose=False).positions
        got = bvh_blender.canonical_from_armature(obj, action, 0, 0, slot, scale=k, frames=frames).positions
    except (AcclaimError, ValueError):
        return None
    if got.shape != want.shape or not np.isfinite(got).all():
        return None
    return (first, ratio) if np.abs(got - want).max() < TOLERANCE_M else None


def verified_clip(index, obj, action, slot=None):
    """(clip id, first key, action frames per file frame) of the library BVH clip an armature
    Blender's BVH importer made plays, or None when none is verified."""
    span = key_span(action, slot)
    if span is None:
        return None
    for f in candidates(index, obj, action, span[2]):
        found = plays_file(obj, action, slot, f.path, span)
        if found is not None:
            return (f.clip, *found)
    return None
