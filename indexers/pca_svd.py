"""PCA-SVD segmentation and segment matching (thesis 2.1.3 and 2.1.5, after Barbic et al. 2004).

Segmentation: for a fixed reduced dimension r (the smallest with preserved information E_r > tau on
the first k frames), the projection error e_i of the first i frames onto their best r-dim hyperplane
rises at a steady slope within one behaviour and faster when a new one starts. A boundary is cut where
d_i = e_i - e_{i-l} exceeds the mean of the earlier d_j by k_sigma standard deviations (checked after
i0 frames); the search then restarts at the boundary. e_i is the sum of the D - r smallest eigenvalues
of the scatter matrix of the first i frames, which equals the SVD projection error exactly; the scatter
matrices come from running sums (no SVD per frame) and are diagonalised in vectorised blocks (while
fewer than D frames are in, the smaller centred Gram matrix is diagonalised instead). Past D frames,
e_i is estimated by Rayleigh-Ritz with a rigorous error bound, and a test is redone with exact
eigenvalues when it is closer to its threshold than the bounds allow, so the boundaries are exactly
those of one full eigen-decomposition per frame (see :func:`first_boundary`). ``warmup`` (ours,
0 = the thesis) waits for 0.5 s of derivatives before the first test, so the standard deviation is not
taken from two or three samples.

Frame parameters (k, l, i0) are the thesis's counts at 120 frames/s and are scaled to the rate of the
data (the library indexes at 30 frames/s: k = 60, l = 15, i0 = 75 there), so they keep their meaning in
seconds (k = 2 s, l = 0.5 s, i0 = 2.5 s).
"""

import numpy as np

from .base import register
from .segments import (SegmentTechnique, combined_information, live_columns, own_residual, prefix_scatters,
                       projection_residual, reduced_dimension, scale_frames)

BLOCK = 16  # frames diagonalised per vectorised block
MIN_PREVIOUS = 2  # earlier derivatives needed before any boundary test (a standard deviation needs two)
RITZ_EXTRA = 6  # Rayleigh-Ritz subspace: r + RITZ_EXTRA dims
RITZ_STEPS = 2  # subspace iterations per frame, from the previous block's Ritz vectors
RITZ_MORE = 4  # further iterations for the frames whose bound is still too large
RITZ_MAX_REL = 1e-7  # frames whose error bound exceeds this (relative to e_i) are diagonalised exactly
ROUNDING = 1e-10  # slack (relative to the scatter trace) for rounding in the exact and estimated e_i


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


def bounded_projection_errors(y, r, first, last, start=None):
    """(e, bound, ritz): e_i for i = first..last as :func:`projection_errors`, with |e_i - exact| <= bound_i.

    In scatter blocks e_i comes from Rayleigh-Ritz on a subspace of r + RITZ_EXTRA dims, refined by
    RITZ_STEPS subspace iterations per frame from ``start`` (the Ritz vectors of the previous block's last
    frame; one exact eigh when None), vectorised over the block. The Ritz values are lower bounds of the
    top eigenvalues (interlacing), and each is within |res|^2 / gap of its eigenvalue (quadratic residual
    bound, with the gap to an upper bound of the rest of the spectrum from the Frobenius norms), so
    e_i - bound_i <= exact e_i <= e_i up to rounding (ROUNDING * trace is added). A frame whose bound is
    not below RITZ_MAX_REL * e_i is diagonalised exactly (bound = rounding only). ``ritz``: the Ritz
    vectors of the last frame (start of the next call), None when everything was exact."""
    d = y.shape[1]
    p = r + RITZ_EXTRA
    if p + 2 > d:  # too few live dims for a subspace: exact
        e = projection_errors(y, r, first, last)
        return e, np.zeros_like(e), None
    out = np.empty(last - first + 1)
    bound = np.zeros(last - first + 1)
    q0 = start
    for a in range(first - 1, last, BLOCK):
        b = min(last, a + BLOCK)
        sl = slice(a + 1 - first, b + 1 - first)
        if b < d:
            w = np.linalg.eigvalsh(prefix_grams(y, a, b))
            out[sl] = w[:, :b - r].sum(axis=1)
            bound[sl] = ROUNDING * np.abs(w).sum(axis=1)
            continue
        s = prefix_scatters(y, a, b)
        if q0 is None:
            q0 = np.linalg.eigh(s[0])[1][:, ::-1][:, :p]
        q = np.broadcast_to(q0, (len(s),) + q0.shape)
        for _ in range(RITZ_STEPS):
            q = np.linalg.qr(np.matmul(s, q))[0]
        e, err, ritz = ritz_errors(s, q, r)
        trace = np.trace(s, axis1=1, axis2=2)
        for _ in range(RITZ_MORE):  # frames not yet within RITZ_MAX_REL: more iterations, those only
            bad = np.nonzero(~(err <= RITZ_MAX_REL * np.abs(e)))[0]
            if len(bad) == 0:
                break
            e[bad], err[bad], ritz[bad] = ritz_errors(s[bad], np.linalg.qr(np.matmul(s[bad], ritz[bad]))[0], r)
        bad = ~(err <= RITZ_MAX_REL * np.abs(e))
        if bad.any():
            e[bad] = np.linalg.eigvalsh(s[bad])[:, :d - r].sum(axis=1)
            err[bad] = 0.0
        out[sl] = e
        bound[sl] = err + ROUNDING * np.abs(trace)
        q0 = ritz[-1, :, :p]
    return out, bound, q0


def ritz_errors(s, q, r):
    """(trace - sum of the top r Ritz values, their error bound, the Ritz vectors) of the scatter
    matrices ``s`` (B, D, D) on the orthonormal bases ``q`` (B, D, p); see bounded_projection_errors."""
    sq = np.matmul(s, q)
    theta, u = np.linalg.eigh(np.matmul(q.transpose(0, 2, 1), sq))
    theta, u = theta[:, ::-1], u[:, :, ::-1]
    ritz = np.matmul(q, u)
    res = np.matmul(sq, u) - ritz * theta[:, None, :]
    res2 = np.sum(res * res, axis=1)                           # squared residual norm per Ritz vector
    # S in the basis [top r Ritz vectors, other Ritz vectors, complement]: the complement block's
    # Frobenius norm, then an upper bound of the spectrum outside the top r Ritz pairs
    rest2 = np.sum(s * s, axis=(1, 2)) - np.sum(theta * theta, axis=1) - 2.0 * res2.sum(axis=1)
    upper = np.maximum(theta[:, r], np.sqrt(np.maximum(rest2, 0.0))) + np.sqrt(res2[:, r:].sum(axis=1))
    gap = theta[:, r - 1] - upper
    e = np.trace(s, axis1=1, axis2=2) - theta[:, :r].sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(gap > 0, r * res2[:, :r].sum(axis=1) / gap, np.inf)
    return e, err, ritz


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


def first_boundary(y, k, tau, l, i0, k_sigma, warmup=0, full_dim=None, exact=False):
    """Frames from the start of ``y`` to the first boundary (the i at which d_i jumps), or None.

    A boundary is tested once ``warmup`` (at least 2) derivatives d_j have been collected. ``full_dim``:
    the frame dimension before :func:`segments.live_columns` dropped constant columns (caps r).

    By default e_i comes from :func:`bounded_projection_errors`; every test is decided only when it is
    farther from its threshold than the errors of e_i (and of the mean and standard deviation of the
    earlier d_j, which move by at most the largest error of a d_j) can reach; otherwise the search is
    redone with the exact e_i (``exact=True``, one eigvalsh per frame), so the boundary is the exact one."""
    m, d = y.shape
    d = full_dim or d
    i0 = max(i0, k + l)
    warmup = max(MIN_PREVIOUS, warmup)
    if m < i0 + warmup + 1:
        return None
    r = min(initial_rank(y, k, tau), d - 1)
    e = np.full(m + 1, np.nan)
    worst = 0.0  # largest error bound of any e_i so far
    ritz = None
    total = total_sq = 0.0
    count = 0
    a, block = k - 1, max(8, i0 + warmup - k + 2)  # first block: just past the first test
    while a < m:
        b = min(m, a + block)
        block = min(2 * block, BLOCK)
        if exact:
            e[a + 1:b + 1] = projection_errors(y, r, a + 1, b)
        else:
            e[a + 1:b + 1], bound, ritz = bounded_projection_errors(y, r, a + 1, b, ritz)
            worst = max(worst, float(bound.max()))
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
        tested = n_before >= warmup
        hit = tested & (dv > mean + k_sigma * std)
        if not exact:
            # d_j errs by <= 2 worst, so do the mean and the standard deviation (1-Lipschitz in the
            # largest change of the samples); plus rounding of the running sums
            margin = 2.0 * worst * (2.0 + k_sigma) + 1e-9 * (np.abs(dv) + np.abs(mean) + k_sigma * std)
            close = tested & (np.abs(dv - (mean + k_sigma * std)) <= margin)
            if hit.any():
                close &= i <= i[np.argmax(hit)]  # tests after the first hit do not matter
            if close.any():
                return first_boundary(y, k, tau, l, i0, k_sigma, warmup, full_dim, exact=True)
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
    defaults = {"k": 240, "tau": 0.9, "l": 60, "i0": 300, "k_sigma": 3.0, "warmup": 60,
                "similarity": "subspace", "equal_tol": 0.02}
    threshold = 2.4  # global match threshold on the subspace distance, pooled-F1 optimum (notes/segmentation.md)

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["similarity"] not in ("subspace", "information"):
            raise ValueError(f"pca_svd: similarity must be 'subspace' or 'information', "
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
