"""DTW-Quat (thesis 4.2.2): DTW over joint rotations compared as unit quaternions.

Representation: for every joint its rotation relative to its parent expressed in the common
world rest axes, L_b = W_parent^-1 W_b (from ``MotionData.world``). This is the dof rotation M of
the file conjugated by the bone's rest axes C (L = C M C^-1); unlike M it means the same thing on
every CMU subject, whose ASF files give each bone its own axes. The root is kept as its tilt
only (its world rotation with the turn about the vertical removed), so the distance does not
depend on where the actor faces, yet lying, handstands and cartwheels still count.

Local cost: ``distance="chordal"`` sum_b w_b (1 - (q_b . q'_b)^2) = sum_b w_b sin^2(theta_b),
which is the squared Frobenius distance of the rotation matrices / 8, a monotone function of
each joint's geodesic angle theta_b, and one matrix product per block of library;
``distance="rms_chordal"`` (default) its square root; ``distance="geodesic"`` is the thesis's
sum_b w_b 2/pi theta_b (exact, but an arccos per joint and cell: about 20 times slower at scale).
With ``weighting="motion"`` (default) the query frames are weighted by how much the query moves
(:func:`dtw.motion_weights`).

A query longer than 8 s is searched by its most active 8 s (``max_query_seconds=8``, as dtw_3d):
on held-out subject folds mean AP 0.767 either way and cross-subject AP 0.581 against 0.579 for
the whole query, fusion 0.812 / 0.709 against 0.815 / 0.711, while fusion's slowest Find Similar
on the shared clips went from 17.8 s to 6.9 s (docs/generalisation.md). ``max_query_seconds=0`` searches the whole query (the thesis).
"""

import numpy as np

from ..registry import register
from .per_search import kept
from .technique import DTWTechnique
from . import local_costs as lc
from ...io_amc.errors import ParameterError
from ...io_amc.rotations import quat_conjugate, quat_multiply

# Joints that carry the pose: every CMU joint with a dof except the small end effectors (hands,
# fingers, thumbs, toes, wrists) and the fixed hip joints.
QUAT_JOINTS = ["root", "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head",
               "lclavicle", "lhumerus", "lradius", "rclavicle", "rhumerus", "rradius",
               "lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot"]


def without_heading(q):
    """Remove the turn about the world z axis: q = t s with t about z; returns s."""
    t = np.zeros_like(q)
    t[..., 0], t[..., 3] = q[..., 0], q[..., 3]
    norm = np.linalg.norm(t, axis=-1, keepdims=True)
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-12), np.array([1.0, 0, 0, 0]))
    return quat_multiply(quat_conjugate(t), q)


def mirror_names(names):
    """Index map swapping left and right joints (lfemur <-> rfemur, ...)."""
    pos = {n: i for i, n in enumerate(names)}
    return [pos.get(("r" + n[1:]) if n[0] == "l" else ("l" + n[1:]) if n[0] == "r" else n, i)
            for i, n in enumerate(names)]


def mirror_world(world, names):
    """World rotations of the left-right mirror image (x -> -x, left and right swapped)."""
    q = np.asarray(world)[:, mirror_names(names)] * np.array([1.0, 1.0, -1.0, -1.0])
    return q


def relative_rotations(world, parents):
    """(F, J, 4) L_b = W_parent^-1 W_b (the root, parent -1: its tilt), hemisphere made
    continuous; ``parents`` is the skeleton's hierarchy (:attr:`MotionData.parents`)."""
    world = np.asarray(world, np.float64)
    if parents is None:
        raise ParameterError("dtw_quat: the motion has no joint hierarchy (MotionData.parents)")
    parents = np.asarray(parents, dtype=np.int64)
    out = np.empty_like(world)
    child = parents >= 0
    out[:, child] = quat_multiply(quat_conjugate(world[:, parents[child]]), world[:, child])
    out[:, ~child] = without_heading(world[:, ~child])
    sign = np.where(out[..., :1] < 0, -1.0, 1.0)
    return out * sign


DISTANCES = ("rms_chordal", "chordal", "geodesic")
GEODESIC_BOUND = 0.8785      # min over (0, pi/2] of (2 theta / pi) / sin^2 theta = 0.87857


@register
class DTWQuat(DTWTechnique):
    name = "dtw_quat"
    title = "DTW, quaternion distance"
    summary = "Dynamic time warping on joint rotations"
    defaults = {"mode": "subsequence", "band": None, "distance": "rms_chordal", "mirror": False,
                "weighting": "motion", "max_query_seconds": 8.0, "two_way": 0.0}
    default_joints = QUAT_JOINTS
    # One global threshold per distance and weighting on the normalised cost (DTW cost / query
    # frames), the F1-best over all 7 x 94 (query, clip) pairs of the shared labels
    # (bench/dtw_ap.py dtw_quat distance=... weighting=... --thresholds).
    THRESHOLDS = {("rms_chordal", "motion"): 0.1705, ("chordal", "motion"): 0.0209, ("geodesic", "motion"): 0.0753,
                  ("rms_chordal", "none"): 0.154, ("chordal", "none"): 0.029, ("geodesic", "none"): 0.074}
    threshold = THRESHOLDS[("rms_chordal", "motion")]
    # Whole-clip mode: the thesis's regression (section 4.1) fitted on the same pairs
    # (bench/dtw_ap.py dtw_quat --fit-whole), threshold (Y+ + Y-) / 2 as in the thesis.
    whole_coefficients = np.array([272.71333, 53.7207, 16.02773, 0.59743, 2.08339])
    whole_threshold = 50.0

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["distance"] not in DISTANCES:
            raise ParameterError(f"dtw_quat: distance must be one of {', '.join(DISTANCES)}, not {self.params['distance']!r}")
        self.threshold = self.THRESHOLDS[(self.params["distance"], self.params["weighting"])]

    def features(self, data):
        self.require_joints(data, self.default_joints)
        return {"quat": relative_rotations(data.world, data.parents).astype(np.float32),
                "joint_names": np.array(data.joint_names)}

    def joint_weights(self, names):
        return np.full(len(names), 1.0 / len(names))

    def _query_quats(self, qdata, idx, mirror):
        """The query's rotations relative to their parents (mirrored), columns of ``idx``;
        computed once per search (:func:`per_search.one_search`)."""
        cols = self.query_indices(qdata, idx)

        def make():
            world = mirror_world(qdata.world, qdata.joint_names) if mirror else qdata.world
            return relative_rotations(world, qdata.parents)[:, cols]
        return kept(self, qdata, ("quats", bool(mirror), tuple(int(c) for c in cols)), make)

    def library_operands(self, features, idx, w):
        q = np.asarray(features["quat"])[:, idx]
        if self.params["distance"] != "geodesic":
            return (lc.quat_embedding(q, w),)
        return (np.ascontiguousarray(q.reshape(len(q), -1), dtype=np.float32),)

    def query_variants(self, qdata, names, idx, w):
        out = []
        for mirror in ((False, True) if self.params["mirror"] else (False,)):
            q = self._query_quats(qdata, idx, mirror)
            if self.params["distance"] == "chordal":
                e = lc.quat_embedding(q, w)
                cost = (lambda ops, e=e: lc.chordal_from_embeddings(e, ops[0]))
            elif self.params["distance"] == "rms_chordal":
                e = lc.quat_embedding(q, w)
                cost = (lambda ops, e=e: np.sqrt(lc.chordal_from_embeddings(e, ops[0]), out=None))
            else:
                qq = q.astype(np.float32)
                cost = (lambda ops, qq=qq: lc.geodesic(qq, ops[0].reshape(len(ops[0]), -1, 4), w))
            cost.ops = ((lc.quat_embedding(q, w),) if self.params["distance"] != "geodesic"
                        else (np.ascontiguousarray(q.reshape(len(q), -1), dtype=np.float32),))
            cost.weights = w
            out.append((cost, len(q), mirror))
        return out

    bound_rank = 16

    def bound_rows(self, ops, weights):
        """The weighted embeddings e of the operands (geodesic operands hold raw quaternions,
        embedded here with the library's joint ``weights``)."""
        if self.params["distance"] != "geodesic":
            return ops[0]
        q = ops[0]
        n_j = q.shape[1] // 4
        return lc.quat_embedding(q.reshape(len(q), n_j, 4), weights)

    def bound_features(self, ops, basis, weights):
        """Projection of the weighted embedding e: |P (e - e')|^2 <= |e - e'|^2 = 2 chordal."""
        return self.bound_rows(ops, weights) @ basis

    def bound_to_cost(self, v):
        """Lower bound of the local cost from v <= |e - e'|^2 = 2 sum w sin^2 theta. For the
        geodesic cost, 2/pi theta >= GEODESIC_BOUND sin^2 theta on [0, pi/2] (the minimum of
        (2 theta / pi) / sin^2 theta, at theta = 1.166; 2/pi theta >= sin^2 theta itself fails
        for theta > pi/4)."""
        if self.params["distance"] == "rms_chordal":
            return np.sqrt(v / 2.0)
        if self.params["distance"] == "geodesic":
            return GEODESIC_BOUND * (v / 2.0)
        return v / 2.0

    def frame_costs(self, qdata, idx, w, a, b):
        """Local costs between the query's own frames a[t] and b[t] (for the motion weights)."""
        return self.feature_frame_costs({"quat": self._query_quats(qdata, idx, False)}, slice(None), w, a, b)

    # the two-way rescoring (two_way.py) compares feature dicts of clips and queries directly
    def feature_points(self, features, idx):
        return np.asarray(features["quat"])[:, idx]

    def cost_side(self, features, idx, w):
        return np.asarray(features["quat"], np.float64)[:, idx], w

    def side_cost(self, a, b):
        return self._quat_cost(a[0], b[0], a[1])

    def feature_frame_costs(self, features, idx, w, a, b):
        q = np.asarray(features["quat"], np.float64)[:, idx]
        wn = lc.normalise_weights(w)
        dots = np.minimum(np.abs(np.einsum("tjk,tjk->tj", q[a], q[b])), 1.0)
        if self.params["distance"] == "geodesic":
            return (lc.HALF_PI_INV * np.arccos(dots)) @ wn
        chordal = np.maximum((1.0 - dots ** 2) @ wn, 0.0)
        return np.sqrt(chordal) if self.params["distance"] == "rms_chordal" else chordal

    def plain_cost(self, qdata, features, idx, w, mirror):
        q = self._query_quats(qdata, idx, mirror)
        return self._quat_cost(q, np.asarray(features["quat"], np.float64)[:, idx], w)

    def _quat_cost(self, q, lib, w):
        if self.params["distance"] == "chordal":
            return lc.chordal_plain(q, lib, w)
        if self.params["distance"] == "rms_chordal":
            return np.sqrt(np.maximum(lc.chordal_plain(q, lib, w), 0.0))
        return lc.geodesic_plain(q, lib, w)

    def cell_error(self, blocks, variants):
        """float32 error of 1 - e . e' (and of |q . q'|) is below 16 eps; sqrt and arccos near 1
        (arccos(1 - d) ~ sqrt(2 d)) turn an error d into about sqrt(2 d)."""
        eps = 16 * np.finfo(np.float32).eps
        return eps if self.params["distance"] == "chordal" else float(np.sqrt(2 * eps))
