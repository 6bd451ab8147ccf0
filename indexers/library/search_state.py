"""Per-clip values a search computes once and can reuse in later sessions, kept beside the
feature cache: dtw_3d's two-way reference statistics and hubness (``dtw/two_way.py``).

They depend on the library (its hash-chosen reference and hub clips) and on every search
parameter, so each set is one file named by :meth:`TwoWayState.fingerprint` under
``<cache>/search_state/``; a clip's values are taken back only when its content digest still
matches. The files are plain arrays (``allow_pickle=False``); an unreadable one is ignored and
written again, and a cache folder that cannot be written only costs the recomputation."""

import os
import time

from .cache import MARKER, STATE_FOLDER, STATE_PREFIX, CorruptEntry, _atomic_savez, read_npz

FOLDER = STATE_FOLDER
PREFIX = STATE_PREFIX
KEEP = 8            # newest files kept; older ones (other parameters, an older library) are removed
MAX_BYTES = 64 << 20


def _state(prepared):
    return getattr(getattr(prepared, "state", None), "two_way", None)


def holders(technique, prepared):
    """The (technique, prepared) pairs whose states hold such values: the technique itself, or a
    fusion's members with their own prepared views, those its feedback seeds are searched on too
    when they are others (their files are the members' own, shared with the member searched
    alone)."""
    members = getattr(technique, "members", None)
    state = getattr(prepared, "state", None)
    if members is not None and isinstance(state, list) and len(state) == len(members):
        seeds = getattr(state, "seeds", None) or ()
        return list(zip(members, state)) + [(m, s) for m, s, v in zip(members, seeds, state) if s is not v]
    return [(technique, prepared)]


def state_path(cache_dir, technique, prepared):
    """(the two-way state of ``prepared``, its file) or (state or None, None) when it has none
    or cannot be keyed."""
    state = _state(prepared)
    if state is None:
        return None, None
    fp = state.fingerprint(technique)
    if fp is None:
        return state, None
    return state, os.path.join(cache_dir, FOLDER, f"{PREFIX}{fp}.npz")


def load(cache_dir, technique, prepared):
    """Fill ``prepared``'s two-way states (:func:`holders`) from their stored files, when there
    are ones that read; True when one was read."""
    return any([_load(cache_dir, t, p) for t, p in holders(technique, prepared)])


def _load(cache_dir, technique, prepared):
    state, path = state_path(cache_dir, technique, prepared)
    if path is None or not os.path.isfile(path) or os.path.getsize(path) > MAX_BYTES:
        return False
    try:
        state.absorb(read_npz(path, required=("clips", "content", "mu", "sd", "hub")))
    except (CorruptEntry, OSError, ValueError, KeyError):
        return False  # computed again, and the file replaced at the next save
    return True


def save(cache_dir, technique, prepared):
    """Store ``prepared``'s two-way values (:func:`holders`) when a search computed new ones; a
    failed write is left for the next search (the old file, if any, stays whole)."""
    return any([_save(cache_dir, t, p) for t, p in holders(technique, prepared)])


def _save(cache_dir, technique, prepared):
    state = _state(prepared)
    if state is None or not state.dirty:  # most searches: nothing new, no fingerprint to compute
        return False
    _, path = state_path(cache_dir, technique, prepared)
    if path is None or not os.path.isfile(os.path.join(cache_dir, MARKER)):
        return False   # a cache folder deleted since it was opened is not made again, without its marker
    try:
        _atomic_savez(path, state.export())
    except OSError:
        return False
    state.dirty = False
    _prune(os.path.dirname(path))
    return True


def _prune(folder, stale=3600.0):
    """Remove all but the KEEP newest files of this module's naming, and temporary files of a write
    that was killed over ``stale`` seconds ago (only those)."""
    try:
        listed = os.listdir(folder)
        names = [n for n in listed if n.startswith(PREFIX) and n.endswith(".npz")]
        names.sort(key=lambda n: os.path.getmtime(os.path.join(folder, n)), reverse=True)
        old = [n for n in listed if n.startswith(".tmp-") and n.endswith(".npz")
               and time.time() - os.path.getmtime(os.path.join(folder, n)) > stale]
        for n in names[KEEP:] + old:
            os.unlink(os.path.join(folder, n))
    except OSError:
        pass
