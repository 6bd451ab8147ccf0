"""Feature rows back to file frames: the rows of a clip cover its frames exactly once."""

import numpy as np

from motion_index.indexers.entries import Entry, frame_range
from motion_index.indexers.motion_data import motion_data
from motion_index.io_amc import load_clip


def test_rows_cover_every_file_frame_once(amc_path):
    clip = load_clip(amc_path("35_01"))
    data = motion_data(clip, 30)
    entry = Entry("35_01", "", {}, data.frame_map, clip.frame_count)
    covered = np.concatenate([np.arange(a, b + 1) for a, b in
                              (frame_range(entry, r, r) for r in range(data.frame_count))])
    assert np.array_equal(covered, np.arange(1, clip.frame_count + 1))
    assert frame_range(entry, 0, data.frame_count - 1) == (1, clip.frame_count)
    # a segment query keeps the segment's own frames
    part = motion_data(clip, 30, start=101, end=240)
    seg = Entry("35_01", "", {}, part.frame_map, 240)
    assert frame_range(seg, 0, part.frame_count - 1) == (101, 240)
