"""Library entries: one clip's stored features as a technique sees them."""

from dataclasses import dataclass, field

import numpy as np

from ..io_amc.clip import load_clip
from .motion_data import motion_data, INDEX_FPS


@dataclass
class Entry:
    """``features`` is what ``Technique.features`` returned for the clip; ``frame_map`` maps
    feature rows to 1-based frames of the clip's file; ``frames`` is the file's frame count."""

    clip: str
    path: str
    features: dict
    frame_map: np.ndarray
    frames: int = 0
    description: str = ""
    classes: tuple = field(default_factory=tuple)


def entry_from_clip(technique, clip, fps=INDEX_FPS):
    data = motion_data(clip, fps)
    return Entry(clip.name, clip.path, technique.features(data), data.frame_map, clip.frame_count)


def entries_from_paths(technique, paths, fps=INDEX_FPS):
    """Entries computed directly (no cache): for tests and small experiments."""
    return [entry_from_clip(technique, load_clip(p), fps) for p in paths]
