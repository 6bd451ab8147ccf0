"""Body proportions taken out of joint positions, so that clips compare by pose, not by actor.

Three levels:
- :func:`body_scale`: one factor per clip that gives the actor legs of ``REFERENCE_LEG`` meters
  (tall and short actors compare by pose, but a long-armed actor still differs from a short-armed one);
- :func:`limb_positions`: each limb chain (thigh + shin, foot + toes, upper arm + forearm, the
  clavicle) re-drawn at the canonical body's chain length, every other bone scaled by
  :func:`body_scale`. Limb chains mean the same on every skeleton; the spine and neck do not: a
  BVH skeleton may put its root lower in the pelvis and split the spine into other segments, and
  re-drawing those at CMU lengths moves the chest of such a skeleton away from the CMU subject's
  (bench/bvh_twins.py);
- :func:`canonical_positions`: every bone re-drawn at the length of the canonical body's bone
  (``io_amc.canonical.REST``, CMU subject 07), keeping its direction in every frame: the clip's
  motion played on one shared skeleton, right for skeletons segmented as CMU's.

Bones keep their direction in every frame, so the joint angles decide, the proportions do not.
The root path is scaled by :func:`body_scale`, so a stride stays in proportion to the legs.

Both are plain functions of a :class:`MotionData` and need nothing but its positions, rest offsets
and hierarchy; they apply to ASF/AMC and BVH clips alike (both are on the canonical joint names).
"""

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..io_amc.canonical import REST

REFERENCE_LEG = 0.85      # meters: thigh + shin of a typical CMU subject
CMU_METERS_PER_UNIT = 0.0254 / 0.45   # ``:length 0.45`` in inches, the CMU convention of REST's lengths


def body_scale(data):
    """Factor that gives the actor legs (thigh + shin, mean of both sides) of REFERENCE_LEG
    meters, so that tall and short actors compare by pose, not size (1 if the legs are missing)."""
    try:
        leg = np.mean([data.length(s + "femur") + data.length(s + "tibia") for s in "lr"])
    except ValueError:
        return 1.0
    return REFERENCE_LEG / leg if leg > 0 else 1.0


def canonical_lengths(names):
    """Meters per joint of the canonical body (NaN for a name the canonical body lacks)."""
    return np.array([REST[n][2] * CMU_METERS_PER_UNIT if n in REST else np.nan for n in names])


LIMB_CHAINS = (("lfemur", "ltibia"), ("rfemur", "rtibia"), ("lfoot", "ltoes"), ("rfoot", "rtoes"),
               ("lhumerus", "lradius"), ("rhumerus", "rradius"), ("lclavicle",), ("rclavicle",))


def canonical_positions(data):
    """(F, J, 3) positions of the clip's motion on the canonical bone lengths, every bone.

    Each joint's bone vector (its end point minus its parent's) is rescaled to the canonical length
    and the chain is summed again from the root, vectorised over frames. A bone the canonical body
    lacks, or one of zero rest length, is scaled by :func:`body_scale` like the root path.
    Without a hierarchy (``parents`` None) the clip is only scaled by :func:`body_scale`."""
    return _redrawn(data, [(n,) for n in data.joint_names])


def limb_positions(data):
    """(F, J, 3) positions with the limb chains (``LIMB_CHAINS``) at canonical lengths, one factor
    per chain, and every other bone scaled by :func:`body_scale`."""
    return _redrawn(data, LIMB_CHAINS)


def _redrawn(data, chains):
    pos = np.asarray(data.positions, np.float64)
    scale = body_scale(data)
    if data.parents is None:
        return pos * scale
    parents = np.asarray(data.parents)
    own = np.linalg.norm(np.asarray(data.rest_offsets, np.float64), axis=1)
    target = canonical_lengths(data.joint_names)
    factor = np.full(len(own), scale)
    at = {n: j for j, n in enumerate(data.joint_names)}
    for chain in chains:
        ix = [at[n] for n in chain if n in at]
        if not ix or not np.isfinite(target[ix]).all():
            continue
        length = own[ix].sum()
        if length > 1e-9:
            factor[ix] = target[ix].sum() / length
    out = np.empty_like(pos)
    for j in _topological(parents):
        p = parents[j]
        if p < 0:
            out[:, j] = pos[:, j] * scale
        else:
            out[:, j] = out[:, p] + (pos[:, j] - pos[:, p]) * factor[j]
    return out


def _topological(parents):
    """Joint order in which every parent comes before its children."""
    order, seen = [], set()

    def visit(j, depth=0):
        if j in seen:
            return
        if depth > len(parents):
            raise ValueError("the joint hierarchy has a cycle")
        p = parents[j]
        if p >= 0:
            visit(int(p), depth + 1)
        seen.add(j)
        order.append(j)

    for j in range(len(parents)):
        visit(j)
    return order


FOOT_JOINTS = ("lfoot", "rfoot", "ltoes", "rtoes")
FLOOR_PERCENTILE = 5.0


def above_floor(positions, names):
    """Positions with heights measured from the clip's floor: the FLOOR_PERCENTILE-th percentile
    over frames of the lowest foot joint's height (a robust minimum: a jump or a stumble does not
    move it). Lab origins differ (a raised platform, a BVH skeleton whose root sits lower in the
    pelvis, another lab's floor at z = -3 cm), the floor under the feet does not. Unchanged when
    the clip has no foot joints."""
    ix = [names.index(n) for n in FOOT_JOINTS if n in names]
    p = np.array(positions, np.float64)
    if not ix or not len(p):
        return p
    p[..., 2] -= np.percentile(p[:, ix, 2].min(axis=1), FLOOR_PERCENTILE)
    return p


GROUND_SECONDS = 0.5  # either side of a frame: both feet leave the ground for less than twice this
RAMP_SECONDS = 0.25   # either side of a change of level: about the time the body takes to rise onto it


def ground_heights(positions, names, fps, seconds=GROUND_SECONDS, ramp=RAMP_SECONDS):
    """(frames,) the height of the ground under the actor. The lowest foot joint's height, opened
    over +-``seconds`` (its minimum over the window, then the maximum of that): a rise shorter than
    the window (a jump's flight, a stride's swing) goes, a change of level (a step up, a platform)
    stays where it happens. Then its mean over +-``ramp``, so a new level comes in as a short ramp.
    Frames beyond the ends count as the end frame. None when the clip has no foot joints."""
    ix = [names.index(n) for n in FOOT_JOINTS if n in names]
    p = np.asarray(positions, np.float64)
    if not ix or not len(p):
        return None
    g = p[:, ix, 2].min(axis=1)
    h, m = (max(0, int(round(x * fps))) for x in (seconds, ramp))
    if h:
        g = _sliding(g, h).min(axis=1)
        g = _sliding(g, h).max(axis=1)
    return _sliding(g, m).mean(axis=1) if m else g


def _sliding(x, h):
    """(n, 2h + 1) windows of x around each frame, the end values repeated beyond the ends."""
    return sliding_window_view(np.pad(x, h, mode="edge"), 2 * h + 1)


def above_ground(positions, names, fps, whole=None, offset=0):
    """Positions with heights measured from the ground under the actor (:func:`ground_heights`),
    frame by frame: a walk over uneven ground, up a step or on a platform compares as a walk on
    level ground, and no lab's origin or converter's root offset counts. A jump keeps its
    flight; a long time with both feet off the ground (hanging from a bar) looks grounded.
    ``whole``: the positions of a longer motion these frames were cut from at row ``offset``,
    whose ground they stand on (measured on all of it, so the cut's ends do not change it).
    Unchanged when the clip has no foot joints."""
    p = np.array(positions, np.float64)
    g = ground_heights(p if whole is None else whole, names, fps)
    if g is not None:
        p[..., 2] -= g[offset:offset + len(p), None]
    return p
