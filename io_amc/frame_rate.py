"""A clip's frame rate: from the skeleton's ``:documentation`` (``fps:30``, ``fps 60``, ``60 fps``,
``frame rate 60``, and ``NN Hz`` where the words say it is the capture rate: ``captured at 60 Hz``,
``sampled at 60Hz``, ``60 Hz capture``, ``sampling rate of 100 Hz``), else from an ``_<fps>`` suffix
of the motion's file name (HDM05: ``HDM_bd_01-01_01_120.amc``), else the CMU rate, 120.

A bare ``Hz`` is never the rate: filter cut-offs are written in Hz too (``filtered at 6 Hz``,
``low-pass 10Hz``, ``cut-off frequency 6 Hz``).

The file-name rule needs at least three ``_``-separated parts and a common capture rate as the last
one, so CMU trial numbers (``35_30.amc``: subject 35, trial 30) are never read as rates.
"""

import os
import re

from .errors import AcclaimError

DEFAULT_FPS = 120.0
# rates a file may state: below 1 frame/s the index's 30 frames/s would multiply the frames (a
# stated 0.01 made a 300-frame clip nearly a million rows), above 10000 no capture runs
MIN_FPS, MAX_FPS = 1.0, 10000.0
NAME_RATES = frozenset((24, 25, 30, 48, 50, 60, 100, 120, 200, 240, 250, 300, 480, 500, 960, 1000))
_NUMBER = r"(\d+(?:\.\d+)?)"
_DOC = re.compile(rf"(?<![a-z])(?:fps|frame[ _-]?rate)\s*[:=]?\s*{_NUMBER}|{_NUMBER}\s*fps(?![a-z])", re.I)
# NN Hz after words of capturing or of a capture rate, or before a word of capture
_RATE = r"(?:frame|sampl(?:e|ing)|captur(?:e|ing)|record(?:ing)?|acquisition|camera|tracking)"
_HZ = re.compile(rf"(?<![a-z])(?:(?:captured|recorded|sampled|acquired|tracked|filmed)\s+(?:at|with)\s+"
                 rf"|{_RATE}[ _-]?(?:rate|frequency)\s*(?:of|was|is|=|:)?\s*){_NUMBER}\s*hz(?![a-z])"
                 rf"|(?<![\w.]){_NUMBER}\s*hz[ _-]+(?:motion[ _-]+)?(?:capture|sampling|recording|acquisition|"
                 rf"tracking|mocap|frame[ _-]?rate)(?![a-z])", re.I)


def documented_fps(skeleton):
    """(fps, where) from the first :documentation line that states a rate, or None."""
    for number, text in getattr(skeleton, "documentation_lines", ()):
        m = _DOC.search(text) or _HZ.search(text)
        if m:
            fps = float(m.group(1) or m.group(2))
            if not MIN_FPS <= fps <= MAX_FPS:
                raise AcclaimError(skeleton.path, number, f"frame rate {fps:g} frames/s ({m.group(0).strip()!r}) "
                                   f"is outside {MIN_FPS:g}-{MAX_FPS:g}")
            return fps, f"{os.path.basename(skeleton.path)} line {number} ({m.group(0).strip()})"
    return None


def name_fps(amc_path):
    """(fps, where) from an ``_<fps>`` suffix of the file name, or None."""
    stem = os.path.splitext(os.path.basename(os.fspath(amc_path)))[0]
    parts = stem.split("_")
    if len(parts) >= 3 and parts[-1].isdigit() and int(parts[-1]) in NAME_RATES:
        return float(parts[-1]), f"file name suffix _{parts[-1]}"
    return None


def clip_fps(skeleton, amc_path):
    """(fps, where it came from) of a motion of ``skeleton`` read from ``amc_path``."""
    return documented_fps(skeleton) or name_fps(amc_path) or (DEFAULT_FPS, "not stated in the files: the CMU rate")
