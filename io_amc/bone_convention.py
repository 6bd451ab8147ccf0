"""Blender's bone convention for Acclaim skeletons, as numpy: rest matrices, pose conversion and the
key arrays of a clip (no bpy, so it is tested without Blender; ``operators.importer`` writes them).

Bone convention (the same for every subject): a joint with axis frame C gets the Blender rest matrix
P = G C K^-1, where K is a signed axis permutation chosen from the axis of C's frame nearest to the
bone's ASF direction (CMU limbs: -Y, so K = diag(1, -1, -1); spine: +Y, K = I; clavicles: +-X). The
pose rotation is then R = K M K^-1 for the dof rotation M, i.e. the AMC angles about the frame's axes
become angles about the bone's own axes, identical on every subject's armature, so actions swap
between armatures joint for joint. A bone therefore points along its frame's nearest axis (within ~40
degrees of the ASF direction for clavicles, ~20 for feet and necks); heads sit exactly on the ASF
joints, so the motion is exact.
"""

import numpy as np

from .amc import read_amc
from .asf import read_asf
from .clip import clip_from_motion
from .resample import sample_times
from .rotations import make_continuous, matrix_to_quat, quat_conjugate, quat_multiply
from .skeleton import Rest, Y_UP_TO_Z_UP as G
from .units import auto_scale

ROOT = "root"
ROOT_LENGTH_M = 0.1  # the root bone is drawn 10 cm long, pointing up


def bone_path(name):
    """``pose.bones["<name>"]`` with ``\\`` and ``"`` escaped as Blender's RNA paths need (what
    bpy.utils.escape_identifier does), so a bone of any legal name can be animated."""
    return 'pose.bones["' + name.replace("\\", "\\\\").replace('"', '\\"') + '"]'


MIN_LENGTH_M = 0.001  # Blender drops zero-length bones


def convention_k(axes, direction):
    """Signed axis permutation K (3x3) for a joint with axis frame ``axes`` (C) whose bone runs
    along ``direction`` (world, rest): K^-1 maps the bone's Y to the frame axis nearest the bone,
    and the bone's X to the frame's X (or, when the bone runs along X, to the frame's Y)."""
    d = np.asarray(axes).T @ np.asarray(direction, dtype=np.float64)
    if not np.any(d):
        d = np.array([0.0, 1.0, 0.0])
    k = int(np.argmax(np.abs(d)))
    y = np.zeros(3)
    y[k] = 1.0 if d[k] >= 0 else -1.0
    x = np.zeros(3)
    x[1 if k == 0 else 0] = 1.0
    z = np.array([x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]])
    return np.array([x, y, z])  # rows: the bone's axes in the joint's frame (K^-1 = K^T)


class BlenderRest:
    """Rest data of an armature built from ``rest`` at ``scale`` Blender units per file unit:
    per joint (root first) the head (armature space), rest matrix P, K, the bone length and the
    Euler order and axis signs that make pose Euler angles equal the AMC angles."""

    def __init__(self, rest, scale):
        self.rest = rest
        self.scale = float(scale)
        n = len(rest)
        self.names = list(rest.names)
        self.heads = self.scale * (rest.heads @ G.T)
        self.k = np.empty((n, 3, 3))
        self.p = np.empty((n, 3, 3))
        self.lengths = np.empty(n)
        mpu = auto_scale(rest.skeleton)[0]  # the root's 10 cm and the 1 mm minimum, in file units
        for j in range(n):
            if j == 0:
                direction, length = np.array([0.0, 1.0, 0.0]), ROOT_LENGTH_M / mpu
            else:
                direction = rest.offsets[j]
                length = float(np.linalg.norm(direction))
            self.k[j] = convention_k(rest.axes[j], direction)
            self.p[j] = G @ rest.axes[j] @ self.k[j].T
            self.lengths[j] = max(length, MIN_LENGTH_M / mpu) * self.scale
        self.k_quats = matrix_to_quat(self.k)

    def euler_layout(self, j):
        """(Blender Euler order, [(dof column, euler axis, sign)]) of joint j's rotation dofs:
        K Rd(a) K^-1 = R_axis(sign * a), so fixed-axis Acclaim angles stay one Euler triple."""
        dofs = self.rest.dofs[j]
        k = self.k[j]
        layout, order = [], []
        for col, dof in enumerate(dofs):
            e = np.zeros(3)
            e["xyz".index(dof[1])] = 1.0
            image = k @ e
            axis = int(np.argmax(np.abs(image)))
            layout.append((col, axis, 1.0 if image[axis] > 0 else -1.0))
            order.append("XYZ"[axis])
        order += [a for a in "XYZ" if a not in order]
        return "".join(order), layout

    def pose_quats(self, rotations):
        """Pose quaternions R = K M K^-1 (F, J, 4) from dof rotations M."""
        qk = self.k_quats[None]
        return make_continuous(quat_multiply(quat_multiply(qk, rotations), quat_conjugate(qk)))

    def root_locations(self, translation):
        """Root bone pose location P^-1 (s G t - head) per frame (F, 3)."""
        world = self.scale * (np.asarray(translation) @ G.T)
        return (world - self.heads[0]) @ self.p[0]  # row form of P^T (x - h)


# ---------------------------------------------------------------- parsing (no bpy changes)

class Prepared:
    """One clip converted to key arrays, ready to write: ``channels`` is a list of
    (data_path, index, group, values)."""

    def __init__(self, clip, name, channels, n_frames, fps, source_frames, source_fps=120.0):
        self.source_fps = float(source_fps)  # the file's rate; ``fps`` is the keys' rate
        self.clip = clip
        self.name = name
        self.channels = channels
        self.n_frames = n_frames
        self.fps = fps
        self.source_frames = source_frames


def _euler_values(motion, skeleton, j, name, n_src, times):
    """Raw AMC rotation angles of joint j (radians), sampled at fractional source ``times``."""
    dof_all = skeleton.root_order if j == 0 else skeleton.bones[j - 1].dof
    cols = [k for k, d in enumerate(dof_all) if d.startswith("r")]
    values = motion.channels[name][:, cols]
    if np.array_equal(times, np.arange(n_src)):
        return values
    i0 = np.floor(times).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_src - 1)
    t = (times - i0)[:, None]
    return values[i0] * (1 - t) + values[i1] * t


def prepare_clip(clip, motion, brest, fps, rotation_mode):
    """Key arrays for one clip at ``fps`` (resampled with io_amc's slerp when it differs)."""
    src_n = clip.frame_count
    target = clip.resampled(fps) if fps != clip.fps else clip
    rest = brest.rest
    channels = []
    loc = brest.root_locations(target.translation)
    for i in range(3):
        channels.append((bone_path(ROOT) + ".location", i, ROOT, loc[:, i]))
    quats = brest.pose_quats(target.rotations) if rotation_mode == 'QUATERNION' else None
    times = sample_times(src_n, clip.fps, fps) if quats is None else None
    for j, name in enumerate(rest.names):
        if not rest.dofs[j] or (j and name not in motion.channels):
            continue
        path = bone_path(name)
        if quats is not None:
            for i in range(4):
                channels.append((path + ".rotation_quaternion", i, name, quats[:, j, i]))
        else:
            _, layout = brest.euler_layout(j)
            angles = _euler_values(motion, rest.skeleton, j, name, src_n, times)
            for col, axis, sign in layout:
                channels.append((path + ".rotation_euler", axis, name, sign * angles[:, col]))
    return Prepared(target, clip.name, channels, target.frame_count, float(fps), src_n, clip.fps)


def parse(asf_path, amc_paths, keep_complete=False):
    """Read the skeleton and every motion (each at its own frame rate, ``frame_rate``); raises
    AcclaimError before anything is built."""
    skeleton = read_asf(asf_path)
    rest = Rest(skeleton)
    results = []
    for path in amc_paths:
        motion = read_amc(path, skeleton, keep_complete=keep_complete)
        results.append((clip_from_motion(skeleton, motion, rest=rest), motion))
    return skeleton, results
