"""A digest of the code that computes stored values, so that a cache or a table made by another
version of the readers or the techniques is made again rather than read back as this version's
(after an upgrade, the same parameters could mean other positions: stored dtw_3d features of an
earlier version differed from today's by up to 0.46 m)."""

import hashlib
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PARTS = ("io_amc", "indexers")   # the readers and the techniques ...
SKIPPED = ("evaluation", "__pycache__")   # ... but not the evaluation, which stores nothing a search reads

_DIGEST = None


def source_files():
    """The package's ``.py`` files under PARTS (SKIPPED folders left out), sorted."""
    paths = []
    for top in PARTS:
        for folder, dirs, files in os.walk(os.path.join(ROOT, top)):
            dirs[:] = sorted(d for d in dirs if d not in SKIPPED)
            paths += [os.path.join(folder, f) for f in files if f.endswith(".py")]
    return sorted(paths)


def code_version():
    """16 hex digits of the bytes of :func:`source_files` (computed once per process: 2.7 ms here).
    A file that cannot be read counts by its name alone."""
    global _DIGEST
    if _DIGEST is None:
        h = hashlib.sha256()
        for path in source_files():
            h.update(os.path.relpath(path, ROOT).encode() + b"\0")
            try:
                with open(path, "rb") as f:
                    h.update(f.read())
            except OSError:
                pass
        _DIGEST = h.hexdigest()[:16]
    return _DIGEST
