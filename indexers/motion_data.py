"""The per-clip arrays every technique starts from, at the indexing frame rate."""

from dataclasses import dataclass

import numpy as np

from ..io_amc.kinematics import forward_kinematics
from ..io_amc.resample import sample_times
from ..io_amc.rotations import make_continuous, slerp
from ..io_amc.skeleton import Y_UP_TO_Z_UP
from ..io_amc.errors import ParameterError

INDEX_FPS = 30.0


@dataclass
class MotionData:
    """``positions`` (F, J, 3) meters, Blender Z-up; ``world`` and ``local`` (F, J, 4) world and
    dof quaternions; ``frame_map`` (F,) the 1-based frame of the source file each row comes from;
    ``rest_offsets`` (J, 3) bone vectors in meters (for body-size measures); ``parents`` (J,) each
    joint's parent joint (-1 for the root), from the skeleton's hierarchy."""

    joint_names: list
    positions: np.ndarray
    world: np.ndarray
    local: np.ndarray
    fps: float
    frame_map: np.ndarray
    rest_offsets: np.ndarray
    name: str = ""
    parents: tuple = None
    absent: tuple = ()
    whole: "MotionData" = None  # the motion a :meth:`segment` was cut from (its context), and
    offset: int = 0             # the row of ``whole`` the segment starts at

    @property
    def frame_count(self):
        return len(self.positions)

    def length(self, bone):
        """Rest length in meters of a bone by name."""
        return float(np.linalg.norm(self.rest_offsets[self.joint_names.index(bone)]))

    def segment(self, start, end):
        """Rows whose source frames lie in start..end (1-based inclusive); the segment keeps the
        motion it was cut from as ``whole``, for measures that look beyond its ends."""
        keep = (self.frame_map >= start) & (self.frame_map <= end)
        if not keep.any():
            raise ParameterError(f"frames {start}-{end} select nothing in {self.name}")
        idx = np.nonzero(keep)[0]
        sl = slice(idx[0], idx[-1] + 1)
        return MotionData(self.joint_names, self.positions[sl], self.world[sl], self.local[sl], self.fps,
                          self.frame_map[sl], self.rest_offsets, self.name, self.parents, self.absent,
                          self.whole or self, self.offset + int(idx[0]))


def motion_data(clip, fps=INDEX_FPS, start=None, end=None):
    """MotionData of a clip (optionally frames start..end, 1-based inclusive) at ``fps``."""
    if start is not None or end is not None:
        clip = clip.sliced(start or 1, end or clip.frame_count)
    offset = (start or 1) - 1
    src_fps = clip.fps
    res = clip.resampled(fps) if fps and fps != clip.fps else clip
    scale = clip.meters_per_unit  # Auto: comparable metres for files of any lab or tool
    pos, world = forward_kinematics(res.rest, res.translation, res.rotations, scale, blender=True)
    n = len(pos)
    frame_map = offset + 1 + np.rint(np.arange(n) * (src_fps / res.fps)).astype(np.int64)
    offsets = scale * (clip.rest.offsets @ Y_UP_TO_Z_UP.T)
    return MotionData(list(res.rest.names), pos, make_continuous(world), make_continuous(res.rotations),
                      res.fps, frame_map, offsets, clip.name, tuple(int(p) for p in res.rest.parents))


def canonical_data(canon, fps=INDEX_FPS, start=None, end=None):
    """MotionData of a :class:`io_amc.bvh_canonical.CanonicalMotion` (a BVH clip on the CMU joints),
    optionally file frames start..end (1-based inclusive), at ``fps``: positions interpolated
    linearly and rotations by slerp between the file's frames, as for AMC clips."""
    fm = np.asarray(canon.frame_map)
    keep = np.ones(len(fm), bool)
    if start is not None:
        keep &= fm >= start
    if end is not None:
        keep &= fm <= end
    if not keep.any():
        raise ParameterError(f"frames {start}-{end} select nothing in {canon.name}")
    rows = np.nonzero(keep)[0]
    pos, world, local, fm = canon.positions[rows], canon.world[rows], canon.local[rows], fm[rows]
    src = canon.fps
    if fps and fps != src:
        t = sample_times(len(rows), src, fps)
        i0 = np.floor(t).astype(np.int64)
        frac = t - i0
        i1 = np.minimum(i0 + 1, len(rows) - 1)
        if np.all(frac == 0):
            pos, world, local = pos[i0], world[i0], local[i0]
        else:
            w = frac[:, None, None]
            pos = pos[i0] * (1 - w) + pos[i1] * w
            f = np.broadcast_to(frac[:, None], world[i0].shape[:-1])
            world, local = slerp(world[i0], world[i1], f), slerp(local[i0], local[i1], f)
        fm = fm[0] + np.rint(t).astype(np.int64)  # rows are consecutive file frames
    else:
        fps = src
    return MotionData(list(canon.joint_names), pos, make_continuous(world), make_continuous(local), float(fps),
                      np.asarray(fm, np.int64), canon.rest_offsets, canon.name, tuple(canon.parents),
                      tuple(getattr(canon, "absent", ())))
