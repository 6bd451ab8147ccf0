"""A clip: one AMC motion on its ASF skeleton, as arrays ready for kinematics and indexing."""

import os
import re
from dataclasses import dataclass, replace

import numpy as np

from .amc import read_amc
from .asf import read_asf
from .errors import AcclaimError, ParameterError
from .frame_rate import DEFAULT_FPS, clip_fps
from .kinematics import forward_kinematics
from .resample import resample
from .rotations import euler_quat, make_continuous
from .skeleton import Rest
from .units import auto_scale

CMU_FPS = DEFAULT_FPS


@dataclass
class Clip:
    """``translation`` (F, 3): root position in file units, Y-up; ``rotations`` (F, J, 4): the dof
    rotation M of every joint (root first, then the skeleton's bones) as quaternions; ``fps`` the
    source rate and ``fps_source`` where it came from (see ``frame_rate``)."""

    name: str
    skeleton: object
    rest: Rest
    translation: np.ndarray
    rotations: np.ndarray
    fps: float = CMU_FPS
    path: str = ""
    complete: bool = True
    fps_source: str = ""

    @property
    def frame_count(self):
        return len(self.translation)

    @property
    def joint_names(self):
        return self.rest.names

    @property
    def meters_per_unit(self):
        """The Auto scale of the skeleton (``units.auto_scale``): its declared units whenever they
        give a person-sized figure, so positions of clips from different tools are comparable."""
        return auto_scale(self.skeleton)[0]

    def positions(self, scale=None, blender=True):
        """Joint end points per frame (F, J, 3), meters in Blender's Z-up world by default."""
        return self.kinematics(scale, blender)[0]

    def kinematics(self, scale=None, blender=True):
        """(positions, world quaternions) as in :func:`forward_kinematics`."""
        if scale is None:
            scale = self.meters_per_unit
        return forward_kinematics(self.rest, self.translation, self.rotations, scale, blender)

    def resampled(self, fps):
        """The same motion at ``fps`` frames per second."""
        if fps == self.fps:
            return self
        trans, rots = resample(self.translation, self.rotations, self.fps, fps)
        return replace(self, translation=trans, rotations=rots, fps=float(fps))

    def sliced(self, start, end):
        """Frames start..end, 1-based inclusive, as a new clip."""
        if not (1 <= start <= end <= self.frame_count):
            raise ParameterError(f"frame range {start}-{end} is outside clip {self.name} (1-{self.frame_count})")
        return replace(self, translation=self.translation[start - 1:end], rotations=self.rotations[start - 1:end])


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


def clip_from_motion(skeleton, motion, name=None, fps=None, rest=None):
    """A :class:`Clip` of ``motion``; ``fps`` None takes the rate from the files (``frame_rate``)."""
    rest = rest or Rest(skeleton)
    name = name or os.path.splitext(os.path.basename(motion.path))[0]
    if fps is None:
        fps, source = clip_fps(skeleton, motion.path)
    else:
        source = "given"
    return Clip(name, skeleton, rest, root_translation(skeleton, motion), dof_rotations(rest, motion),
                float(fps), motion.path, motion.complete, source)


def _stem_prefix(asf_stem, amc_stem):
    """True when the ASF's stem starts the AMC's stem and ends at a separator (``HDM_bd`` for
    ``HDM_bd_01-01_01_120``, not for ``HDM_bdx_01``); case-insensitive."""
    a, m = asf_stem.lower(), amc_stem.lower()
    return m.startswith(a) and (len(m) == len(a) or m[len(a)] in "_- .")


def _asfs_in(folder):
    """Sorted names of the .asf files in ``folder`` (none when it cannot be listed)."""
    try:
        with os.scandir(folder) as it:
            return sorted(e.name for e in it if e.name.lower().endswith(".asf") and e.is_file())
    except OSError:
        return []


def find_asf(amc_path, listings=None):
    """The skeleton of an AMC: in the AMC's folder, then in its parent, the first of
    1. the CMU subject number (``35/35_01.amc`` -> ``35.asf``),
    2. the ASF whose stem is the longest prefix of the AMC's stem (``HDM_bd_01-01_01_120.amc`` ->
       ``HDM_bd.asf``, beside ``HDM_dg.asf`` and others),
    3. the only ASF of the folder.
    ``listings`` (a dict, folder -> its ASF names) lets a caller looking up many motions (the library
    scan) list each folder once. Raises AcclaimError listing what was tried."""
    amc_path = os.path.abspath(os.fspath(amc_path))
    folder = os.path.dirname(amc_path)
    stem = os.path.splitext(os.path.basename(amc_path))[0]
    subject = re.split(r"[_\-\s]", stem, maxsplit=1)[0]
    tried = []
    for where in (folder, os.path.dirname(folder)):
        if listings is None:
            asfs = _asfs_in(where)
        else:
            if where not in listings:
                listings[where] = _asfs_in(where)
            asfs = listings[where]
        stems = {os.path.splitext(f)[0]: f for f in asfs}
        if subject.isdigit():
            exact = [f for s, f in stems.items() if s == subject] or [f for s, f in stems.items()
                                                                      if s.lower() == subject.lower()]
            if exact:
                return os.path.join(where, exact[0])
        prefixes = sorted((s for s in stems if _stem_prefix(s, stem)), key=lambda s: (-len(s), s))
        if prefixes:
            return os.path.join(where, stems[prefixes[0]])
        if len(asfs) == 1:
            return os.path.join(where, asfs[0])
        if not asfs:
            tried.append(f"{where}: no .asf file")
        else:
            shown = ", ".join(asfs[:6]) + (f" and {len(asfs) - 6} more" if len(asfs) > 6 else "")
            tried.append(f"{where}: {len(asfs)} ASFs ({shown}), none named after the motion")
        if where == os.path.dirname(where):
            break
    rules = (f"{subject}.asf (subject number), an ASF whose name starts {stem!r}, or the only ASF"
             if subject.isdigit() else f"an ASF whose name starts {stem!r}, or the only ASF")
    raise AcclaimError(amc_path, None, f"no skeleton found: looked for {rules} in the motion's folder "
                       f"and its parent; {'; '.join(tried)}")


def load_clip(amc_path, asf_path=None, fps=None, keep_complete=False, skeleton=None):
    """Read an AMC (and its ASF, found by :func:`find_asf` unless given) into a :class:`Clip`;
    ``fps`` None takes the rate from the files."""
    if skeleton is None:
        skeleton = read_asf(asf_path or find_asf(amc_path))
    motion = read_amc(amc_path, skeleton, keep_complete=keep_complete)
    return clip_from_motion(skeleton, motion, fps=fps)
