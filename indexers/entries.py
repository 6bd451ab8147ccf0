"""Library entries: one clip's stored features as a technique sees them."""

from dataclasses import dataclass, field

import numpy as np

from ..io_amc.clip import load_clip
from .motion_data import motion_data, INDEX_FPS


@dataclass
class Entry:
    """``features`` is what ``Technique.features`` returned for the clip; ``frame_map`` maps
    feature rows to 1-based frames of the clip's file; ``frames`` is the file's frame count;
    ``content`` the digest of the file the features were made from ("" when not from a cache)."""

    clip: str
    path: str
    features: dict
    frame_map: np.ndarray
    frames: int = 0
    description: str = ""
    classes: tuple = field(default_factory=tuple)
    content: str = ""


def frame_range(entry, first_row, last_row):
    """1-based inclusive file frames covered by feature rows first_row..last_row of ``entry``:
    a row stands for the source frames up to the next row, the last row up to the clip's end."""
    fm = np.asarray(entry.frame_map)
    start = int(fm[first_row])
    if last_row + 1 < len(fm):
        end = int(fm[last_row + 1]) - 1
    else:
        end = max(int(fm[last_row]), int(getattr(entry, "frames", 0) or 0))
    return start, max(start, end)


def entry_from_clip(technique, clip, fps=INDEX_FPS):
    data = motion_data(clip, fps)
    return Entry(clip.name, clip.path, technique.features(data), data.frame_map, clip.frame_count)


def entries_from_paths(technique, paths, fps=INDEX_FPS):
    """Entries computed directly (no cache): for tests and small experiments."""
    return [entry_from_clip(technique, load_clip(p), fps) for p in paths]
