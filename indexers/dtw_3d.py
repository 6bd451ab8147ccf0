"""DTW-3D (thesis 4.2.1): DTW over Kovar-Gleicher windowed 3-D point cloud distances.

Each frame becomes a cloud of joint positions (``MotionData.positions``: meters, Blender Z-up)
over a window of rho frames either side. Two clouds are compared after the rotation about the
vertical z axis and the shift in the ground (x, y) plane that align them best, in closed form
(:func:`local_costs.optimal_alignment`), so neither where the actor stands nor where he faces
matters. The local cost is the weighted root mean square distance in meters (weights sum to 1).

The thesis gives neither rho nor weights: rho = 1 at 30 frames/s (a window of 3 frames, 0.1 s,
like rho = 4 at the CMU's 120 frames/s) and equal weights over 18 joints that span the body
(pelvis, hips, knees, ankles, toes bases, spine, neck, head top, shoulders, elbows, wrists);
hands, fingers and toes add little but cost.
"""

import numpy as np

from .base import register
from .dtw import DTWTechnique
from .dtw_quat import mirror_names
from . import local_costs as lc

Z0 = 1.0          # meters subtracted from heights before the float32 products (see cloud_operands)

CLOUD_JOINTS = ["root", "lhipjoint", "lfemur", "ltibia", "lfoot", "rhipjoint", "rfemur", "rtibia", "rfoot",
                "lowerback", "thorax", "head", "lclavicle", "lhumerus", "lradius",
                "rclavicle", "rhumerus", "rradius"]


@register
class DTW3D(DTWTechnique):
    name = "dtw_3d"
    title = "DTW, 3-D point cloud distance"
    defaults = {"mode": "subsequence", "band": None, "rho": 1, "mirror": False, "normalise_size": True}
    default_joints = CLOUD_JOINTS
    threshold = 0.120            # normalised cost: mean RMS distance in meters per query frame
    whole_coefficients = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    whole_threshold = 50.0

    def features(self, data):
        p = np.asarray(data.positions, np.float64)
        if self.params["normalise_size"]:
            p = p * body_scale(data)
        return {"positions": p.astype(np.float32), "joint_names": np.array(data.joint_names)}

    def joint_weights(self, names):
        return np.full(len(names), 1.0 / len(names))

    def _clouds(self, positions, idx):
        return lc.window_clouds(np.asarray(positions, np.float64)[:, idx], self.params["rho"])

    def _query_positions(self, qdata, mirror):
        p = np.asarray(qdata.positions, np.float64)
        if self.params["normalise_size"]:
            p = p * body_scale(qdata)
        if mirror:
            p = p[:, mirror_names(qdata.joint_names)] * np.array([-1.0, 1.0, 1.0])
        return p

    def library_operands(self, features, idx, w):
        return lc.cloud_operands(self._clouds(features["positions"], idx), lc.cloud_weights(w, self.params["rho"]), Z0)

    def query_variants(self, qdata, names, idx, w):
        cw = lc.cloud_weights(w, self.params["rho"])
        out = []
        for mirror in ((False, True) if self.params["mirror"] else (False,)):
            hor, ver = lc.cloud_operands(self._clouds(self._query_positions(qdata, mirror), idx), cw, Z0)
            lh, lv = lc.cloud_query_operands(hor, ver)
            cost = (lambda ops, lh=lh, lv=lv: lc.cloud_distance_from_operands(lh, lv, ops[0], ops[1]))
            cost.spread = float(ver[:, -1].max())
            out.append((cost, len(hor), mirror))
        return out

    def cell_error(self, blocks, variants):
        """|sqrt(d) - sqrt(d')| <= sqrt(|d - d'|), and the float32 error of d = P + P' - 2 zz -
        2 |(a, b)| is below 16 eps (P + P') (no term is larger than P + P')."""
        lib = max(float(b[3][1][:, -1].max()) for b in blocks.blocks)
        query = max(v[0].spread for v in variants)
        return float(np.sqrt(16 * np.finfo(np.float32).eps * (lib + query)))

    def plain_cost(self, qdata, features, idx, w, mirror):
        """float64 closed-form costs for every pair (vectorised over pairs, not via BLAS)."""
        cw = lc.cloud_weights(w, self.params["rho"])
        return cloud_distance_f64(self._clouds(self._query_positions(qdata, mirror), idx),
                                  self._clouds(features["positions"], idx), cw)


REFERENCE_LEG = 0.85     # meters: thigh + shin of a typical CMU subject


def body_scale(data):
    """Factor that gives the actor legs (thigh + shin, mean of both sides) of REFERENCE_LEG
    meters, so that tall and short actors compare by pose, not size (1 if the legs are missing)."""
    try:
        leg = np.mean([data.length(s + "femur") + data.length(s + "tibia") for s in "lr"])
    except ValueError:
        return 1.0
    return REFERENCE_LEG / leg if leg > 0 else 1.0


def cloud_distance_f64(ca, cb, w):
    """Closed-form point cloud distance in float64 from centred coordinates (n, K, 3) x (m, K, 3)."""
    w = lc.normalise_weights(w)
    ca, cb = np.asarray(ca, np.float64), np.asarray(cb, np.float64)

    def centred(c):
        cen = c[:, :, :2].transpose(0, 2, 1) @ w                # (F, 2)
        h = c[:, :, :2] - cen[:, None, :]
        spread = np.einsum("k,fkd->f", w, h ** 2) + np.einsum("k,fk->f", w, c[:, :, 2] ** 2)
        return h, c[:, :, 2], spread

    ha, za, pa = centred(ca)
    hb, zb, pb = centred(cb)
    wa = ha * w[None, :, None]
    a = wa[:, :, 0] @ hb[:, :, 0].T + wa[:, :, 1] @ hb[:, :, 1].T
    b = wa[:, :, 0] @ hb[:, :, 1].T - wa[:, :, 1] @ hb[:, :, 0].T
    zz = (za * w) @ zb.T
    d = pa[:, None] + pb[None, :] - 2 * zz - 2 * np.hypot(a, b)
    return np.sqrt(np.maximum(d, 0.0))
