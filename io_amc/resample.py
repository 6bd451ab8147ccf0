"""Resampling a clip to another frame rate: slerp for rotations, lerp for translations."""

import numpy as np

from .rotations import make_continuous, slerp


def sample_times(n_frames, src_fps, dst_fps):
    """Source-frame positions (0-based, fractional) of the target frames over the clip's span."""
    if n_frames <= 1 or src_fps == dst_fps:
        return np.arange(n_frames, dtype=np.float64)
    ratio = src_fps / dst_fps
    whole = round(ratio)
    if abs(ratio - whole) < 1e-9 and whole >= 1:
        return np.arange(0, n_frames, whole, dtype=np.float64)
    count = int(np.floor((n_frames - 1) / ratio + 1e-9)) + 1
    return np.arange(count, dtype=np.float64) * ratio


def resample(translation, rotations, src_fps, dst_fps):
    """Translations (F, 3) and rotations (F, J, 4) at ``dst_fps``; exact frames when whole."""
    times = sample_times(len(translation), src_fps, dst_fps)
    i0 = np.floor(times).astype(np.int64)
    frac = times - i0
    if np.all(frac == 0):
        return translation[i0].copy(), rotations[i0].copy()
    i1 = np.minimum(i0 + 1, len(translation) - 1)
    t = frac[:, None]
    trans = translation[i0] * (1 - t) + translation[i1] * t
    q = make_continuous(rotations)
    rots = slerp(q[i0], q[i1], np.broadcast_to(frac[:, None], q[i0].shape[:-1]))
    return trans, rots
