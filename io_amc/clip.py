"""A clip: one AMC motion on its ASF skeleton, as arrays ready for kinematics and indexing."""

import os
import re
from dataclasses import dataclass

import numpy as np

from .amc import read_amc
from .asf import read_asf
from .errors import AcclaimError
from .kinematics import forward_kinematics
from .resample import resample
from .rotations import euler_quat, make_continuous
from .skeleton import Rest

CMU_FPS = 120.0


@dataclass
class Clip:
    """``translation`` (F, 3): root position in CMU units, Y-up; ``rotations`` (F, J, 4): the dof
    rotation M of every joint (root first, then the skeleton's bones) as quaternions."""

    name: str
    skeleton: object
    rest: Rest
    translation: np.ndarray
    rotations: np.ndarray
    fps: float = CMU_FPS
    path: str = ""
    complete: bool = True

    @property
    def frame_count(self):
        return len(self.translation)

    @property
    def joint_names(self):
        return self.rest.names

    def positions(self, scale=None, blender=True):
        """Joint end points per frame (F, J, 3), meters in Blender's Z-up world by default."""
        return self.kinematics(scale, blender)[0]

    def kinematics(self, scale=None, blender=True):
        """(positions, world quaternions) as in :func:`forward_kinematics`."""
        if scale is None:
            scale = self.skeleton.meters_per_unit
        return forward_kinematics(self.rest, self.translation, self.rotations, scale, blender)

    def resampled(self, fps):
        """The same motion at ``fps`` frames per second."""
        if fps == self.fps:
            return self
        trans, rots = resample(self.translation, self.rotations, self.fps, fps)
        return Clip(self.name, self.skeleton, self.rest, trans, rots, float(fps), self.path, self.complete)

    def sliced(self, start, end):
        """Frames start..end, 1-based inclusive, as a new clip."""
        if not (1 <= start <= end <= self.frame_count):
            raise ValueError(f"frame range {start}-{end} is outside clip {self.name} (1-{self.frame_count})")
        return Clip(self.name, self.skeleton, self.rest, self.translation[start - 1:end],
                    self.rotations[start - 1:end], self.fps, self.path, self.complete)


def dof_rotations(rest, motion):
    """M per joint and frame (F, J, 4) from the AMC angles (identity where a joint has no
    rotation dof); one vectorised pass per dof order, not per joint."""
    skeleton = rest.skeleton
    groups = {}
    for j, name in enumerate(rest.names):
        dof_all = skeleton.root_order if j == 0 else skeleton.bones[j - 1].dof
        cols = [k for k, d in enumerate(dof_all) if d.startswith("r")]
        if cols and name in motion.channels:
            order = "".join(dof_all[k][1] for k in cols)
            groups.setdefault(order, []).append((j, motion.channels[name][:, cols]))
    quats = np.zeros((motion.frame_count, len(rest), 4))
    quats[..., 0] = 1.0
    for order, items in groups.items():
        joints = [j for j, _ in items]
        quats[:, joints] = euler_quat(np.stack([v for _, v in items], axis=1), order)
    return make_continuous(quats)


def root_translation(skeleton, motion):
    values = motion.channels.get("root")
    trans = np.tile(np.asarray(skeleton.root_position, dtype=np.float64), (motion.frame_count, 1))
    if values is not None:
        for k, d in enumerate(skeleton.root_order):
            if d in ("tx", "ty", "tz"):
                trans[:, "xyz".index(d[1])] += values[:, k]
    return trans


def clip_from_motion(skeleton, motion, name=None, fps=CMU_FPS):
    rest = Rest(skeleton)
    name = name or os.path.splitext(os.path.basename(motion.path))[0]
    return Clip(name, skeleton, rest, root_translation(skeleton, motion), dof_rotations(rest, motion),
                float(fps), motion.path, motion.complete)


def find_asf(amc_path):
    """The ASF beside an AMC, by CMU subject number (``35/35_01.amc`` -> ``35/35.asf``), else the
    only ASF in the folder."""
    folder = os.path.dirname(os.path.abspath(amc_path))
    stem = os.path.splitext(os.path.basename(amc_path))[0]
    subject = re.split(r"[_\-\s]", stem, maxsplit=1)[0]
    candidate = os.path.join(folder, subject + ".asf")
    if os.path.isfile(candidate):
        return candidate
    try:
        asfs = sorted(f for f in os.listdir(folder) if f.lower().endswith(".asf"))
    except OSError:
        asfs = []
    if len(asfs) == 1:
        return os.path.join(folder, asfs[0])
    for f in asfs:  # case-insensitive subject match
        if os.path.splitext(f)[0].lower() == subject.lower():
            return os.path.join(folder, f)
    raise AcclaimError(amc_path, None, f"no skeleton found: expected {candidate} beside the motion")


def load_clip(amc_path, asf_path=None, fps=CMU_FPS, keep_complete=False, skeleton=None):
    """Read an AMC (and its ASF, found beside it unless given) into a :class:`Clip`."""
    if skeleton is None:
        skeleton = read_asf(asf_path or find_asf(amc_path))
    motion = read_amc(amc_path, skeleton, keep_complete=keep_complete)
    return clip_from_motion(skeleton, motion, fps=fps)
