"""PPCA segmentation and segment matching (thesis 2.1.4 and 2.1.5, after Barbic et al. 2004).

A Gaussian is fitted to the first n frames (from the current start; n = k, k + Delta, k + 2 Delta, ...):
mean x̄, C = (W W^T + sigma^2 I) / (n - 1) with W = V_r (Sigma_r^2 - sigma^2 I)^(1/2) and sigma^2 the mean
of the D - r discarded squared singular values (r fixed from the first k frames at tau). H(n) is the
average Mahalanobis distance of the next T frames under that Gaussian. H falls while one behaviour
goes on and rises when the next T frames belong to a new one; a boundary is cut at a peak of H that
follows a valley and rises above it by more than R = (H_max - H_min) / 10 (H_max, H_min over the curve
from the current start), at frame n of the peak; the search restarts there.

Frame parameters (k, T, Delta) are thesis counts at 120 frames/s, scaled to the data's rate (30 frames/s
in the library: k = T = 38, Delta = 3).
"""

import numpy as np

from ..registry import register
from .common import SegmentTechnique, combined_information, live_columns, ppca_mahalanobis, scale_frames
from .pca_svd import initial_rank, information_match
from ...io_amc.errors import ParameterError

BLOCK = 32  # model sizes diagonalised per vectorised block


def mahalanobis_curve(y, k, T, delta, tau, full_dim=None):
    """(sizes, H): H[j] = average Mahalanobis distance of rows sizes[j]..sizes[j]+T-1 under the PPCA
    model of rows 0..sizes[j]-1 (thesis eq. 2.8). Empty when fewer than k + T rows. ``full_dim``: the
    frame dimension before :func:`segments.live_columns` dropped constant (all-zero) columns of ``y``;
    sigma^2 is the mean of all full_dim - r discarded eigenvalues, the dropped ones being 0."""
    m, live = y.shape
    d = full_dim or live
    sizes = np.arange(k, m - T + 1, delta)
    if len(sizes) == 0:
        return sizes, np.empty(0)
    r = min(initial_rank(y, k, tau), d - 1)
    c1 = np.concatenate([np.zeros((1, live)), np.cumsum(y, axis=0)])
    h = np.empty(len(sizes))
    c2 = y[:sizes[0]].T @ y[:sizes[0]]
    prev = sizes[0]
    for a in range(0, len(sizes), BLOCK):
        blk = sizes[a:a + BLOCK]
        # running sums of outer products: the rows added since the previous model size, per size
        step = np.zeros((len(blk), delta, live))
        rows = np.arange(delta)[None, :] + np.concatenate([[prev], blk[:-1]])[:, None]
        ok = rows < blk[:, None]
        step[ok] = y[rows[ok]]
        scatter = np.matmul(step.transpose(0, 2, 1), step)
        scatter[0] += c2
        np.cumsum(scatter, axis=0, out=scatter)
        c2 = scatter[-1].copy()
        prev = blk[-1]
        n = blk.astype(np.float64)
        mean = c1[blk] / n[:, None]
        scatter -= (n[:, None] * mean)[:, :, None] * mean[:, None, :]
        w, v = np.linalg.eigh(scatter)
        lam = w[:, ::-1][:, :r]
        u = v[:, :, ::-1][:, :, :r]
        trace = np.trace(scatter, axis1=1, axis2=2)
        sigma2 = np.maximum((trace - lam.sum(axis=1)) / (d - r), 1e-12 * np.maximum(trace, 1e-300) / d)
        z = y[blk[:, None] + np.arange(T)[None, :]] - mean[:, None, :]
        p = np.matmul(z, u)
        inside = np.sum(p * p / np.maximum(lam, sigma2[:, None])[:, None, :], axis=(1, 2))
        outside = (np.sum(z * z, axis=(1, 2)) - np.sum(p * p, axis=(1, 2))) / sigma2
        h[a:a + len(blk)] = (n - 1) * (inside + outside) / T
    return sizes, h


def valley_peak(h, divisor=10.0):
    """Index of the first peak of ``h`` that rises above the lowest value before it by more than
    R = (max(h) - min(h)) / divisor, or None. The peak is the maximum of the rise, which ends where ``h``
    falls R below its running maximum (or at the end)."""
    if len(h) < 3:
        return None
    big = (h.max() - h.min()) / divisor
    if not big > 0:
        return None
    rise = h - np.minimum.accumulate(h)
    up = np.nonzero(rise > big)[0]
    if len(up) == 0:
        return None
    j = up[0]
    run_max = np.maximum.accumulate(h[j:])
    down = np.nonzero(h[j:] < run_max - big)[0]
    end = j + (down[0] if len(down) else len(h) - j)
    return int(j + np.argmax(h[j:end]))


def ppca_boundaries(x, k, T, delta, tau, divisor=10.0):
    """Segment starts (rows of ``x``) plus len(x), restarting at every boundary (thesis 2.1.4)."""
    n = len(x)
    bounds = [0]
    while True:
        s = bounds[-1]
        y, full = live_columns(x[s:] - x[s])
        sizes, h = mahalanobis_curve(y, k, T, delta, tau, full)
        peak = valley_peak(h, divisor)
        if peak is None:
            break
        bounds.append(s + int(sizes[peak]))
    bounds.append(n)
    return bounds


@register
class Ppca(SegmentTechnique):
    """PPCA segments; matched by the thesis's preserved-information test (``similarity="information"``,
    see pca_svd.PcaSvd) or by default by a symmetric PPCA Mahalanobis ratio: d = (log(H(B|A)/H(A|A)) +
    log(H(A|B)/H(B|B))) / 2 with H(B|A) the average Mahalanobis distance of B's frames under A's PPCA
    Gaussian (eq. 2.8 applied to a whole segment). 0 when each segment is as likely under the other's
    model as under its own; lower is better."""

    name = "ppca"
    title = "PPCA segments"
    summary = "Probabilistic PCA segments (Barbic et al.)"
    defaults = {"k": 150, "T": 150, "tau": 0.95, "delta": 10, "r_divisor": 10.0,
                "similarity": "mahalanobis", "equal_tol": 0.02}
    threshold = 2.9  # global match threshold on the Mahalanobis log ratio, pooled-F1 optimum (bench/segmentation.py --ap)

    # frame counts at 120 frames/s, fractions and factors
    limits = {"k": (2, 10 ** 6), "T": (1, 10 ** 6), "tau": (1e-6, 1), "delta": (1, 10 ** 6), "r_divisor": (1e-6, 1e6),
              "equal_tol": (0, 1)}

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["similarity"] not in ("mahalanobis", "information"):
            raise ParameterError(f"ppca: similarity must be 'mahalanobis' or 'information', "
                             f"not {self.params['similarity']!r}")

    def cache_key(self):
        """Only the segmentation parameters change the stored features (not the similarity)."""
        return {key: self.params[key] for key in ("k", "T", "tau", "delta", "r_divisor")} | {"components": self.components}

    def segment_rows(self, x, fps):
        """Boundaries of ``x``; the first model has at least 2 frames: k under 6 (thesis frames) is one
        frame at 30 frames/s, a model without variance whose H overflowed (numpy warnings, NaN H)."""
        p = self.params
        return ppca_boundaries(x, max(2, scale_frames(p["k"], fps)), scale_frames(p["T"], fps),
                               scale_frames(p["delta"], fps), p["tau"], p["r_divisor"])

    def pair_distance(self, a, b):
        if self.params["similarity"] == "information":
            return 1.0 - min(combined_information(a, b))
        own_a, own_b = ppca_mahalanobis(a, a), ppca_mahalanobis(b, b)
        if not (0 < own_a < np.inf and 0 < own_b < np.inf):
            return np.inf  # a one-frame segment has no model
        return 0.5 * (np.log(ppca_mahalanobis(a, b) / own_a) + np.log(ppca_mahalanobis(b, a) / own_b))

    def pair_match(self, a, b, distance):
        if self.params["similarity"] == "information":
            return information_match(a, b, self.params["tau"], self.params["equal_tol"])
        return distance <= self.threshold

    @staticmethod
    def _sigma2(vals, r, total, d):
        """PPCA noise variance: the mean discarded eigenvalue (as ppca_mahalanobis), per segment."""
        kept = np.arange(vals.shape[1])[None, :] < r[:, None]
        lam = np.where(kept, vals, 0.0)
        return kept, np.maximum((total - lam.sum(axis=1)) / (d - r), 1e-12 * np.maximum(total, 1e-300) / d)

    def own_terms(self, index):
        """H(B|B) of every library segment and its PPCA model (r capped at D - 1, sigma^2, weights)."""
        d = index.dim
        r = np.minimum(index.r, d - 1)
        kept, sigma2 = self._sigma2(index.vals, r, index.total, d)
        # a one-frame segment (or one without variance) has no model and no sigma^2 to divide by
        model = (index.n >= 2) & (index.total > 0)
        kept &= model[:, None]
        sigma2 = np.where(model, sigma2, 1.0)
        index.kept = kept
        index.sigma2 = sigma2
        index.weight = np.where(kept, 1.0 / np.maximum(index.vals, sigma2[:, None]), 0.0)
        own = ppca_mahalanobis_stacked(index.vals * kept, index.weight, sigma2, index.total, index.n, index.n)
        index.own = np.where(model, own, np.inf)

    def distances(self, a, index):
        """The Mahalanobis log-ratio distance of query segment ``a`` to every library segment."""
        fwd, fwd_m, rev, rev_m, dm2 = index.projections(a)
        d = index.dim
        own_a = ppca_mahalanobis(a, a)
        ra = min(a.r, d - 1)
        lam = a.vals[:ra]
        sigma2 = max((a.total - float(lam.sum())) / (d - ra), 1e-12 * max(a.total, 1e-300) / d)
        p = fwd[:, :ra] + index.n[:, None] * fwd_m[:, :ra] ** 2
        h_ab = ppca_mahalanobis_stacked(p, 1.0 / np.maximum(lam, sigma2)[None, :], sigma2,
                                        index.total + index.n * dm2, a.n, index.n)
        if a.n < 2:
            h_ab = np.full(index.count, np.inf)
        p = (rev + a.n * rev_m ** 2) * index.kept
        h_ba = ppca_mahalanobis_stacked(p, index.weight, index.sigma2, a.total + a.n * dm2, index.n, a.n)
        h_ba = np.where(index.n < 2, np.inf, h_ba)
        ok = (0 < own_a < np.inf) & (index.own > 0) & (index.own < np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = 0.5 * (np.log(h_ab / own_a) + np.log(h_ba / index.own))
        return np.where(ok, dist, np.inf)


def ppca_mahalanobis_stacked(p, weight, sigma2, total, n_model, n_other):
    """ppca_mahalanobis from squared projections ``p`` (s, r) onto the model's basis (zero beyond r),
    weights 1 / max(lambda, sigma^2), sigma^2 and the other frames' total about the model's mean."""
    h = np.sum(p * weight, axis=1) + np.maximum(total - p.sum(axis=1), 0.0) / sigma2
    return (n_model - 1) * h / n_other
