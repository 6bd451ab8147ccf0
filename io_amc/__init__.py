"""Acclaim ASF/AMC reading, skeleton, forward kinematics and resampling. No bpy here."""

from .errors import AcclaimError, MotionIndexError, ParameterError
from .asf import Bone, Skeleton, read_asf, parse_asf
from .amc import Motion, read_amc, parse_amc
from .skeleton import Rest, Y_UP_TO_Z_UP
from .kinematics import forward_kinematics
from .resample import resample
from .clip import Clip, load_clip, find_asf, clip_from_motion, CMU_FPS

__all__ = [
    "AcclaimError", "Bone", "Skeleton", "read_asf", "parse_asf", "Motion", "read_amc", "parse_amc",
    "Rest", "Y_UP_TO_Z_UP", "forward_kinematics", "resample", "Clip", "load_clip", "find_asf",
    "clip_from_motion", "CMU_FPS",
]
