"""PCA-SVD segmentation and segment matching (thesis 2.1.3 and 2.1.5, after Barbic et al. 2004).

Segmentation: for a fixed reduced dimension r (the smallest with preserved information E_r > tau on
the first k frames), the projection error e_i of the first i frames onto their best r-dim hyperplane
rises at a steady slope within one behaviour and faster when a new one starts. A boundary is cut where
d_i = e_i - e_{i-l} exceeds the mean of the earlier d_j by k_sigma standard deviations (checked after
i0 frames); the search then restarts at the boundary. e_i is the sum of the D - r smallest eigenvalues
of the scatter matrix of the first i frames, which equals the SVD projection error exactly; the scatter
matrices come from running sums (no SVD per frame) and are diagonalised in vectorised blocks (while
fewer than D frames are in, the smaller centred Gram matrix is diagonalised instead). ``warmup`` (ours,
0 = the thesis) waits for 0.5 s of derivatives before the first test, so the standard deviation is not
taken from two or three samples.

Frame parameters (k, l, i0) are the thesis's counts at 120 frames/s and are scaled to the rate of the
data (the library indexes at 30 frames/s: k = 60, l = 15, i0 = 75 there), so they keep their meaning in
seconds (k = 2 s, l = 0.5 s, i0 = 2.5 s).
"""

import numpy as np

from ..registry import register
from .common import (SegmentTechnique, combined_information, live_columns, own_residual, prefix_scatters,
                       projection_residual, reduced_dimension, scale_frames)
from ...io_amc.errors import ParameterError

BLOCK = 16  # frames diagonalised per vectorised block
MIN_PREVIOUS = 2  # earlier derivatives needed before any boundary test (a standard deviation needs two)


def projection_errors(y, r, first, last):
    """e_i for i = first..last: the total squared projection error of rows 0..i-1 of ``y`` onto their
    best r-dim hyperplane through their mean (sum of the D - r smallest scatter eigenvalues).

    While fewer than D frames are in, the centred Gram matrix of the frames (i x i, zero-padded to the
    block) has the same non-zero eigenvalues and is cheaper to diagonalise than the D x D scatter."""
    d = y.shape[1]
    out = np.empty(last - first + 1)
    for a in range(first - 1, last, BLOCK):
        b = min(last, a + BLOCK)
        if b < d:
            w = np.linalg.eigvalsh(prefix_grams(y, a, b))
            out[a + 1 - first:b + 1 - first] = w[:, :b - r].sum(axis=1)
        else:
            w = np.linalg.eigvalsh(prefix_scatters(y, a, b))
            out[a + 1 - first:b + 1 - first] = w[:, :max(d - r, 0)].sum(axis=1)
    return out


def prefix_grams(y, a, b):
    """Centred Gram matrices of the first i rows of ``y`` for i = a+1..b, zero-padded to (b, b)."""
    h = y[:b] @ y[:b].T
    n = np.arange(a + 1, b + 1)
    col = np.cumsum(h, axis=1)[:, n - 1].T  # (B, b): sums over the first i columns
    mask = np.arange(b)[None, :] < n[:, None]
    col = col * mask
    tot = col.sum(axis=1)
    nf = n.astype(np.float64)
    g = h[None] - (col[:, :, None] + col[:, None, :]) / nf[:, None, None] + (tot / nf ** 2)[:, None, None]
    return g * (mask[:, :, None] & mask[:, None, :])


def initial_rank(y, k, tau):
    z = y[:k] - y[:k].mean(axis=0)
    w = np.linalg.eigvalsh(z.T @ z)[::-1]
    return reduced_dimension(np.maximum(w, 0), float(np.sum(z * z)), tau)


def first_boundary(y, k, tau, l, i0, k_sigma, warmup=0, full_dim=None):
    """Frames from the start of ``y`` to the first boundary (the i at which d_i jumps), or None.

    A boundary is tested once ``warmup`` (at least 2) derivatives d_j have been collected. ``full_dim``:
    the frame dimension before :func:`segments.live_columns` dropped constant columns (caps r)."""
    m, d = y.shape
    d = full_dim or d
    i0 = max(i0, k + l)
    warmup = max(MIN_PREVIOUS, warmup)
    if m < i0 + warmup + 1:
        return None
    r = min(initial_rank(y, k, tau), d - 1)
    e = np.full(m + 1, np.nan)
    total = total_sq = 0.0
    count = 0
    a, block = k - 1, max(8, i0 + warmup - k + 2)  # first block: just past the first test
    while a < m:
        b = min(m, a + block)
        block = min(2 * block, BLOCK)
        e[a + 1:b + 1] = projection_errors(y, r, a + 1, b)
        lo = max(a + 1, i0)
        if lo > b:
            a = b
            continue
        i = np.arange(lo, b + 1)
        dv = e[i] - e[i - l]
        before = np.concatenate([[0.0], np.cumsum(dv)[:-1]]) + total
        before_sq = np.concatenate([[0.0], np.cumsum(dv * dv)[:-1]]) + total_sq
        n_before = count + np.arange(len(dv))
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = before / n_before
            std = np.sqrt(np.maximum(before_sq / n_before - mean * mean, 0.0))
        hit = (n_before >= warmup) & (dv > mean + k_sigma * std)
        if hit.any():
            return int(i[np.argmax(hit)])
        total += dv.sum()
        total_sq += float(dv @ dv)
        count += len(dv)
        a = b
    return None


def pca_svd_boundaries(x, k, tau, l, i0, k_sigma, warmup=0):
    """Segment starts (rows of ``x``) plus len(x): restart at every boundary (thesis 2.1.3).

    A boundary at i frames from the current start cuts before row start + i - 1, the first frame whose
    arrival made the derivative jump. A last piece shorter than k joins the segment before it."""
    n = len(x)
    bounds = [0]
    while True:
        s = bounds[-1]
        y, full = live_columns(x[s:] - x[s])
        i = first_boundary(y, k, tau, l, i0, k_sigma, warmup, full)
        if i is None:
            break
        bounds.append(s + i - 1)
    bounds.append(n)
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < k:
        del bounds[-2]
    return bounds


@register
class PcaSvd(SegmentTechnique):
    """PCA-SVD segments; matches by the preserved-information test of thesis 2.1.5 or (default) by a
    symmetric cross projection error.

    ``similarity="information"`` (the thesis): two segments with reduced dimensions r1, r2 are joined
    (either order; the rows are the same so the centred SVD is the same) and E_r1, E_r2 of the joined
    matrix are computed. The thesis calls it a match when they are "equal" and both exceed tau. They are
    exactly equal only when r1 = r2 (E grows with r), so "equal" means |E_r1 - E_r2| <= ``equal_tol``
    (default 0.02: the extra dimensions of the larger r add at most 2% of the joined variance). The score
    is 1 - min(E_r1, E_r2): the information lost when the joined segment is kept in the smaller of the
    two dimensions (lower is better).

    ``similarity="subspace"`` (default, ours): d = (log(e(B|A)/e(A|A)) + log(e(A|B)/e(B|B))) / 2, e(B|A)
    the mean squared distance of B's frames from A's r-dim hyperplane through A's mean. It is 0 when
    each segment lies on the other's hyperplane as well as on its own, and unlike the joined E_r it is
    not fooled by two segments whose means differ (the mean difference becomes the joined matrix's
    first principal component and raises E_r). The match threshold is in units of this log ratio.
    """

    name = "pca_svd"
    title = "PCA-SVD segments"
    summary = "Segment-wise PCA subspaces (Barbic et al.)"
    defaults = {"k": 240, "tau": 0.9, "l": 60, "i0": 300, "k_sigma": 3.0, "warmup": 60,
                "similarity": "subspace", "equal_tol": 0.02}
    threshold = 2.4  # global match threshold on the subspace distance, pooled-F1 optimum (bench/segmentation.py --ap)

    # frame counts at 120 frames/s, fractions and factors
    limits = {"k": (2, 10 ** 6), "tau": (1e-6, 1), "l": (1, 10 ** 6), "i0": (1, 10 ** 6), "k_sigma": (0, 100),
              "warmup": (0, 10 ** 6), "equal_tol": (0, 1)}

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["similarity"] not in ("subspace", "information"):
            raise ParameterError(f"pca_svd: similarity must be 'subspace' or 'information', "
                             f"not {self.params['similarity']!r}")

    def cache_key(self):
        """Only the segmentation parameters change the stored features (not the similarity)."""
        return {key: self.params[key] for key in ("k", "tau", "l", "i0", "k_sigma", "warmup")} | {"components": self.components}

    def segment_rows(self, x, fps):
        p = self.params
        return pca_svd_boundaries(x, scale_frames(p["k"], fps), p["tau"], scale_frames(p["l"], fps),
                                  scale_frames(p["i0"], fps), p["k_sigma"],
                                  scale_frames(p["warmup"], fps) if p["warmup"] else 0)

    def pair_distance(self, a, b):
        if self.params["similarity"] == "information":
            return 1.0 - min(combined_information(a, b))
        return 0.5 * (np.log(projection_residual(a, b) / own_residual(a))
                      + np.log(projection_residual(b, a) / own_residual(b)))

    def pair_match(self, a, b, distance):
        if self.params["similarity"] == "information":
            return information_match(a, b, self.params["tau"], self.params["equal_tol"])
        return distance <= self.threshold

    def own_terms(self, index):
        """own_residual of every library segment (its mean squared distance from its own hyperplane)."""
        kept = np.arange(index.vals.shape[1])[None, :] < index.r[:, None]
        inside = np.sum(np.where(kept, index.vals, 0.0), axis=1)
        index.own = np.maximum(index.total - inside, 1e-12 * np.maximum(index.total, 1e-300)) / index.n

    def distances(self, a, index):
        """The subspace distance of query segment ``a`` to every library segment (= pair_distance)."""
        fwd, fwd_m, rev, rev_m, dm2 = index.projections(a)
        inside = fwd.sum(axis=1) + index.n * np.sum(fwd_m * fwd_m, axis=1)
        res_ab = np.maximum(index.total + index.n * dm2 - inside, 0.0) / index.n
        inside = rev.sum(axis=1) + a.n * np.sum(rev_m * rev_m, axis=1)
        res_ba = np.maximum(a.total + a.n * dm2 - inside, 0.0) / a.n
        with np.errstate(divide="ignore", invalid="ignore"):
            return 0.5 * (np.log(res_ab / own_residual(a)) + np.log(res_ba / index.own))


def information_match(a, b, tau, equal_tol):
    """The thesis's test: E_r1 "equal" to E_r2 (within ``equal_tol``) and both above tau."""
    e1, e2 = combined_information(a, b)
    return abs(e1 - e2) <= equal_tol and min(e1, e2) > tau
