"""DTW-3D (thesis 4.2.1): DTW over Kovar-Gleicher windowed 3-D point cloud distances.

Each frame becomes a cloud of joint positions (``MotionData.positions``: meters, Blender Z-up)
over a window of rho frames either side. Two clouds are compared after the rotation about the
vertical z axis and the shift in the ground (x, y) plane that align them best, in closed form
(:func:`local_costs.optimal_alignment`), so neither where the actor stands nor where he faces
matters. The local cost is the weighted root mean square distance in meters (weights sum to 1).

The thesis gives neither the window nor weights. The window is rho = 1 frame either side at
30 frames/s (0.1 s in all, like rho = 4 at the CMU's 120 frames/s); ``window_step`` spaces the
window's frames further apart (frames i - rho step .. i + rho step), so that each cloud holds
more of how the pose moves: window_step = 6 (+-0.2 s) ranks better on the shared labels but
prunes far less at scale (bench/dtw_ap.py, bench/scale.py). Equal weights over 18 joints that span the body
(pelvis, hips, knees, ankles, toes bases, spine, neck, head top, shoulders, elbows, wrists);
hands, fingers and toes add little but cost.

Defaults beyond the thesis (bench/dtw_ap.py, notes): the query frames are weighted by how much
the query moves (``weighting="motion"``, :func:`dtw.motion_weights`); ``mode="whole"`` is the
thesis's whole-clip DTW.

Defaults for speed, chosen with held-out subject folds (docs/generalisation.md): one frame per
cloud (``rho=0``), the query not mirrored (``mirror=False``), and a query longer than 8 s searched
by its most active 8 s (``max_query_seconds=8``). On held-out subjects they cost 0.01 to 0.02 mean
AP against rho=1, mirror=True, whole queries, and make a top-10 query at a million spliced
frames 7x faster (bench/scale.py --library spliced) and every Find Similar on the shared clips
take under a second (bench/find_similar.py). ``rho=1, mirror=True, max_query_seconds=0`` is the
earlier default.

Defaults for clips and skeletons nobody tuned on (docs/generalisation.md, docs/bvh.md):
``proportions="limbs"`` re-draws the limb chains at the canonical body's lengths
(indexers/proportions.py), so an actor's proportions and a BVH skeleton's do not decide;
``two_way=0.5`` ranks by the forward and the reverse direction together (two_way.py), so a clip
whose own action is not in the query falls behind. On held-out subjects: mean AP 0.763 and
cross-subject AP 0.696, against 0.751 and 0.680 with one leg-length factor and one way; a BVH
query ranks its AMC twin first 18 of 20 times, against 15 (bench/bvh_twins.py). ``proportions="size", two_way=0``
is the earlier behaviour.

Heights above the ground under the actor (``floor="local"``, proportions.above_ground): frame by
frame from the lowest foot, so a walk over uneven ground, up a step or on a platform compares as a
walk, and no lab's origin or converter's root offset counts (the cgspeed BVH files of subject 03,
whose root sits 0.48 m lower than the AMC's: their AMC twins rank 2nd and 1st, against 83rd and
47th). Held out (subject folds): cross-subject AP 0.792 against 0.766 with heights from the lab's
origin (``floor="none"``, the earlier default), mean AP 0.776 against 0.785 (climbing onto a
platform looks like standing on one); chosen on the folds 17 of 18 times (not when subject 03,
the one who walks over uneven ground, is held out; docs/generalisation.md). ``floor="clip"`` (or True) measures from the clip's floor instead.

Hub correction (``hub=0.5``, two_way.py): each clip's two-way score is lowered in rank by how
well library pieces match it in general (its hubness), so a long clip holding many actions, or a
subject's clip that the same subject's other clips all match, no longer outranks other
subjects' clips of the query's action. The weight is the one the folds choose (among 0, 0.25,
0.5, 0.75 and 1 on the training subjects, 0.5 on 16 of 18 folds and on all 18 subjects). Held
out (leave one subject out, the eighth stop's tables): mean AP 0.771 and cross-subject AP 0.847
with 0.5, against 0.782 and 0.812 with 0.25 (the earlier default) and 0.757 and 0.716 with
``hub=0`` (docs/generalisation.md). ``hub=0`` turns it off.

Match decisions (``match_scale=0.5``): a clip matches when its forward cost is at most the
threshold times (spread / 0.15 m) ** 0.5, the spread being how much the searched query's pose
varies (:func:`pose_spread`). A kick's true matches cost more than a walk's, so one threshold in
meters flags too few of one and too many of the other. Held out (subject folds, the power and the
threshold chosen on the training subjects): F1 0.715 against 0.695 with one threshold, and
0.759 with the power fixed at 0.5 (docs/generalisation.md, bench/match_rules.py). ``match_scale=0`` is the thesis's one global threshold.
"""

import numpy as np

from .. import params as checks
from ..registry import register
from .technique import DTWTechnique, weight_param
from .per_search import kept
from .dtw_quat import mirror_names
from . import local_costs as lc
from ...io_amc.errors import ParameterError
from ..proportions import above_floor, above_ground, body_scale, canonical_positions, limb_positions

SPREAD_REFERENCE = 0.15   # meters: the spread a threshold is given for (near the shared clips' median)
SPREAD_FLOOR = 0.01       # meters: a motionless query's spread counts as this much
Z0 = 1.0          # meters subtracted from heights before the float32 products (see cloud_operands)

CLOUD_JOINTS = ["root", "lhipjoint", "lfemur", "ltibia", "lfoot", "rhipjoint", "rfemur", "rtibia", "rfoot",
                "lowerback", "thorax", "head", "lclavicle", "lhumerus", "lradius",
                "rclavicle", "rhumerus", "rradius"]


@register
class DTW3D(DTWTechnique):
    name = "dtw_3d"
    title = "DTW, 3-D point cloud distance"
    summary = ("Dynamic time warping on joint point clouds (aligned, localises; the best on held-out "
               "subjects among the fast techniques)")
    defaults = {"mode": "subsequence", "band": None, "rho": 0, "window_step": 1, "mirror": False,
                "proportions": "limbs", "floor": "local", "weighting": "motion", "max_query_seconds": 8.0,
                "two_way": 0.5, "match_scale": 0.5, "hub": 0.5, "poses": 2.0}
    default_joints = CLOUD_JOINTS
    kinds = {**DTWTechnique.kinds, "floor": checks.BOOL_OR_TEXT}
    # rho: frames either side in a cloud (15: half a second at 30 frames/s)
    limits = {**DTWTechnique.limits, "rho": (0, 15), "window_step": (1, 30), "match_scale": (0, 2), "hub": (0, 2),
              "poses": (0, 4)}
    # Global threshold on the normalised cost (mean RMS distance in meters per query frame), the
    # F1-best over all (query, clip) pairs of the shared labels (bench/dtw_ap.py --thresholds),
    # per (weighting of the query frames, mirror, window_step); measured for window_step 1 and 6,
    # other steps use the nearer of the two.
    THRESHOLDS = {("motion", True, 1): 0.1154, ("motion", False, 1): 0.1264,
                  ("none", True, 1): 0.0947, ("none", False, 1): 0.095,
                  ("motion", True, 6): 0.1812, ("motion", False, 6): 0.1408,
                  ("none", True, 6): 0.1173, ("none", False, 6): 0.1410}
    # With the limb chains at canonical lengths (the default) the F1-best threshold over the pooled
    # query sets of all 18 shared subjects (tsv, clips, windows; docs/generalisation.md), per
    # ``floor``; chosen on folds it gives held-out F1 0.68 (floor "none") and 0.695 ("local").
    LIMBS_THRESHOLDS = {("none", "motion", False, 1): 0.1040, ("local", "motion", False, 1): 0.1033}
    threshold = LIMBS_THRESHOLDS[("local", "motion", False, 1)]
    # With ``match_scale`` a (the default 0.5) the threshold is for a query of spread
    # SPREAD_REFERENCE and scales with (spread / SPREAD_REFERENCE) ** a (:meth:`match_limit`);
    # F1-best over the same pooled pairs of all 18 subjects (tuned figures: F1 0.771 for floor
    # "none", 0.767 for "local"; held out, with a and the threshold chosen on folds, 0.740 and
    # 0.715, and 0.764 and 0.759 with a fixed at 0.5: bench/match_rules.py).
    SCALED_THRESHOLDS = {("limbs", "none", "motion", False, 1, 0.5): 0.1147,
                         ("limbs", "local", "motion", False, 1, 0.5): 0.1148}
    # Whole-clip mode: the thesis's regression (section 4.1) fitted on the same pairs
    # (bench/dtw_ap.py dtw_3d --fit-whole), threshold (Y+ + Y-) / 2 as in the thesis.
    whole_coefficients = np.array([116.04494, 38.9434, 9.60839, 0.2427, 44.97548])
    whole_threshold = 50.0

    def __init__(self, **params):
        super().__init__(**params)
        self.params["floor"] = floor_name(self.params["floor"])
        if int(self.params["window_step"]) < 1 or int(self.params["rho"]) < 0:
            raise ParameterError("dtw_3d: window_step must be at least 1 and rho at least 0")
        if self.params["proportions"] not in PROPORTIONS:
            raise ParameterError(f"dtw_3d: proportions must be one of {', '.join(PROPORTIONS)}, "
                                 f"not {self.params['proportions']!r}")
        step = 1 if int(self.params["window_step"]) < 4 else 6
        key = (self.params["weighting"], bool(self.params["mirror"]), step)
        self.threshold = self.THRESHOLDS[key]
        limbs = (self.params["floor"],) + key
        if self.params["proportions"] == "limbs" and limbs in self.LIMBS_THRESHOLDS:
            self.threshold = self.LIMBS_THRESHOLDS[limbs]
        a = weight_param(self.name, "match_scale", self.params["match_scale"], "one global threshold")
        self.threshold = self.SCALED_THRESHOLDS.get((self.params["proportions"], self.params["floor"]) + key + (a,),
                                                    self.threshold)

    def match_limit(self, qdata, idx):
        """The threshold on this query's normalised cost: the global threshold times
        (spread / SPREAD_REFERENCE) ** match_scale, with the spread (:func:`pose_spread`) of the
        searched query's cloud joints. A query whose poses vary more (a kick, a cartwheel) has
        larger costs to its true matches than a walk, so one threshold in meters flags too few of
        its matches and too many of the walk's (docs/generalisation.md). 0: the thesis's one
        global threshold."""
        a = float(self.params["match_scale"])
        if a == 0.0:
            return self.threshold
        spread = self._pose_spread(qdata, self.query_indices(qdata, idx))
        return self.threshold * (max(spread, SPREAD_FLOOR) / SPREAD_REFERENCE) ** a

    def query_pose_spread(self, query, joints=None):
        """The spread :meth:`match_limit` scales by, of ``query`` as :meth:`search` searches it
        (its active part, on the joints it has); for the evaluation's fold-chosen rules."""
        joints = self.measured_joints(query.data, joints)
        data = self.active_part(query).data
        return self._pose_spread(data, self.joint_indices_for(list(data.joint_names), joints))

    def _pose_spread(self, qdata, cols):
        """:func:`pose_spread` of the query's columns ``cols`` as the search sees them."""
        return pose_spread(self._query_positions(qdata, False)[:, cols])

    def features(self, data):
        """The positions as float32 (a library clip's, or, in a search, the query's two-way side:
        the positions the search already drew, :meth:`_query_positions`)."""
        self.require_joints(data, self.default_joints)
        p = self._query_positions(data, False)
        return {"positions": p.astype(np.float32), "joint_names": np.array(data.joint_names)}

    def joint_weights(self, names):
        return np.full(len(names), 1.0 / len(names))

    def _query_clouds(self, qdata, idx, mirror):
        cols = self.query_indices(qdata, idx)
        return kept(self, qdata, ("clouds", bool(mirror), tuple(int(c) for c in cols)),
                    lambda: self._clouds(self._query_positions(qdata, mirror), cols))

    def _clouds(self, positions, idx):
        return lc.window_clouds(np.asarray(positions, np.float64)[:, idx], self.params["rho"],
                                int(self.params["window_step"]))

    def _positions(self, data):
        """Positions with the actor's proportions taken out as ``proportions`` says
        (indexers/proportions.py): "limbs" (limb chains at canonical lengths), "canonical" (every
        bone), "size" (one factor from the legs), or "none"; heights measured as ``floor`` says
        (:func:`floor_name`)."""
        redraw = PROPORTIONS[self.params["proportions"]]
        p, names = redraw(data), list(data.joint_names)
        if self.params["floor"] == "clip":
            return above_floor(p, names)
        if self.params["floor"] == "local":  # a segment (a long query's searched part) stands on
            whole = None if data.whole is None else redraw(data.whole)   # its whole motion's ground
            return above_ground(p, names, data.fps, whole, data.offset)
        return p

    def _query_positions(self, qdata, mirror):
        """The query's positions as :meth:`_positions` gives them (mirrored): a search asks for
        them once per candidate it rescores and computes them once (:func:`per_search.one_search`)."""
        def make():
            p = self._positions(qdata)
            return p[:, mirror_names(qdata.joint_names)] * np.array([-1.0, 1.0, 1.0]) if mirror else p
        return kept(self, qdata, ("positions", bool(mirror)), make)

    def library_operands(self, features, idx, w):
        return lc.cloud_operands(self._clouds(features["positions"], idx), lc.cloud_weights(w, self.params["rho"]), Z0)

    def query_variants(self, qdata, names, idx, w):
        cw = lc.cloud_weights(w, self.params["rho"])
        out = []
        for mirror in ((False, True) if self.params["mirror"] else (False,)):
            hor, ver = lc.cloud_operands(self._query_clouds(qdata, idx, mirror), cw, Z0)
            lh, lv = lc.cloud_query_operands(hor, ver)
            cost = (lambda ops, lh=lh, lv=lv: lc.cloud_distance_from_operands(lh, lv, ops[0], ops[1]))
            cost.spread = float(ver[:, -1].max())
            cost.ops = (hor, ver)
            out.append((cost, len(hor), mirror))
        return out

    bound_rank = 12

    def bound_rows(self, ops, weights=None):
        """The heights part of the operands (already weighted; ``weights`` is not needed)."""
        k = ops[0].shape[1] // 2
        return ops[1][:, :k]

    def bound_features(self, ops, basis, weights=None):
        """[|h|, P z]: the squared distance is |h|^2 + |h'|^2 - 2 |sum w conj(u) u'| + |z - z'|^2
        >= (|h| - |h'|)^2 + |P (z - z')|^2 (h the centred ground-plane part, z = sqrt(w) heights)."""
        hor, ver = ops
        k = hor.shape[1] // 2
        radius = np.sqrt(np.einsum("ij,ij->i", hor.astype(np.float64), hor.astype(np.float64)))
        return np.concatenate([radius[:, None].astype(np.float32), ver[:, :k] @ basis], axis=1)

    def bound_to_cost(self, v):
        return np.sqrt(v)

    def cell_error(self, blocks, variants):
        """|sqrt(d) - sqrt(d')| <= sqrt(|d - d'|), and the float32 error of d = P + P' - 2 zz -
        2 |(a, b)| is below 16 eps (P + P') (no term is larger than P + P')."""
        lib = max(float(b[3][1][:, -1].max()) for b in blocks.blocks)
        query = max(v[0].spread for v in variants)
        return float(np.sqrt(16 * np.finfo(np.float32).eps * (lib + query)))

    def frame_costs(self, qdata, idx, w, a, b):
        """Local costs between the query's own frames a[t] and b[t] (for the motion weights)."""
        return self.feature_frame_costs({"positions": self._query_positions(qdata, False)},
                                        self.query_indices(qdata, idx), w, a, b)

    # the two-way rescoring (two_way.py) compares feature dicts of clips and queries directly
    def feature_points(self, features, idx):
        return np.asarray(features["positions"])[:, idx]

    def cost_side(self, features, idx, w):
        """A feature dict's frames as float32 operands for :meth:`side_cost` (both roles), as the
        fast search's: clouds are centred first, so where the actor stands costs no precision."""
        hor, ver = self.library_operands(features, idx, w)
        return (hor, ver) + lc.cloud_query_operands(hor, ver)

    def side_cost(self, a, b):
        """Local costs (the closed form as matrix products) between the frames of two sides."""
        return lc.cloud_distance_from_operands(a[2], a[3], b[0], b[1])

    def feature_frame_costs(self, features, idx, w, a, b):
        c = self._clouds(features["positions"], idx)
        return lc.cloud_pair_distance(c[a], c[b], lc.cloud_weights(w, self.params["rho"]))

    def plain_cost(self, qdata, features, idx, w, mirror):
        """float64 closed-form costs for every pair (vectorised over pairs, not via BLAS)."""
        cw = lc.cloud_weights(w, self.params["rho"])
        return cloud_distance_f64(self._query_clouds(qdata, idx, mirror),
                                  self._clouds(features["positions"], idx), cw)


def pose_spread(points):
    """How much a motion's pose varies, in meters: the root mean square over frames and joints of
    each joint's distance from its mean place relative to the first joint (the root, for the
    cloud joints). ``points``: (frames, joints, 3). Where the actor stands does not count."""
    p = np.asarray(points, np.float64)
    rel = p - p[:, :1]
    return float(np.sqrt(np.mean(np.sum((rel - rel.mean(axis=0)) ** 2, axis=2)))) if len(p) else 0.0


FLOORS = ("none", "clip", "local")


def floor_name(value):
    """``floor`` as one of FLOORS: "none" (heights from the lab's origin), "clip" (from the clip's
    floor, :func:`proportions.above_floor`), "local" (from the ground under the actor, frame by
    frame, :func:`proportions.above_ground`); True and False (or None) are "clip" and "none"."""
    if value is True or value is False or value is None:
        return "clip" if value else "none"
    name = str(value).strip().lower()
    if name not in FLOORS:
        raise ParameterError(f"dtw_3d: floor must be one of {', '.join(FLOORS)} (or true/false), not {value!r}")
    return name


PROPORTIONS = {"canonical": canonical_positions, "limbs": limb_positions,
               "size": lambda data: np.asarray(data.positions, np.float64) * body_scale(data),
               "none": lambda data: np.asarray(data.positions, np.float64)}


def cloud_distance_f64(ca, cb, w):
    """Closed-form point cloud distance in float64 from centred coordinates, (n, K, 3) x (m, K, 3):
    sqrt(P + P' - 2 sum w z z' - 2 sqrt(a^2 + b^2)) with a, b the weighted dot and cross sums of
    the ground-plane coordinates (the plain reference of the fast float32 products)."""
    w = lc.normalise_weights(w)

    def parts(c):
        c = np.asarray(c, np.float64)
        x, y, z = (c[:, :, d].copy() for d in range(3))
        x -= (x @ w)[:, None]
        y -= (y @ w)[:, None]
        return x, y, z, (x * x + y * y + z * z) @ w

    xa, ya, za, pa = parts(ca)
    xb, yb, zb, pb = parts(cb)
    xw, yw = xa * w, ya * w
    a = xw @ xb.T + yw @ yb.T
    b = xw @ yb.T - yw @ xb.T
    zz = (za * w) @ zb.T
    d = pa[:, None] + pb[None, :] - 2 * zz - 2 * np.sqrt(a * a + b * b)
    return np.sqrt(np.maximum(d, 0.0))
