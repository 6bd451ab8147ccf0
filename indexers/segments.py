"""Shared machinery of the two PCA segmentation techniques (thesis chapter 2, after Barbic et al. 2004).

Frames are points in D = 4J dimensions (dof quaternions of the non-root joints: the root's rotation is
the body's orientation, which the thesis leaves out). A segment is summarised by its frame count, mean,
scatter diagonal and the leading eigenpairs of its scatter matrix; every measure between segments
(preserved information of two concatenated segments, cross projection error, PPCA Mahalanobis) is
computed from these summaries, exactly for the combined mean and total variance and to within the
discarded tail for the rest. A joint subset takes the sub-block of every summary (the scatter of a
subset of dims is the principal sub-block of the scatter), so body-part queries need no re-indexing.
"""

import numpy as np

from .base import Technique, Match

THESIS_FPS = 120.0  # the thesis's frame parameters (k, l, i0, T, Delta) are counts at 120 frames/s


def scale_frames(count, fps):
    """A thesis frame count (at 120 frames/s) at ``fps`` frames/s: the same time span, at least 1."""
    return max(1, int(np.floor(count * fps / THESIS_FPS + 0.5)))


def quaternion_frames(local, joints=None, drop_root=True):
    """(F, 4J) frames from (F, J, 4) dof quaternions; ``joints`` selects joints (indices).

    Each joint's track is flipped as a whole so its mean w is >= 0: tracks stay sign-continuous and the
    same rotation gets the same sign in every clip (q and -q are one rotation)."""
    q = np.array(local, dtype=np.float64)
    idx = list(range(q.shape[1])) if joints is None else list(joints)
    if drop_root:
        idx = [j for j in idx if j != 0] or idx
    q = q[:, idx]
    flip = np.where(q[..., 0].mean(axis=0) < 0, -1.0, 1.0)
    q = q * flip[None, :, None]
    return q.reshape(len(q), -1), idx


def reduced_dimension(eigvals_desc, total, tau):
    """Smallest r with preserved information E_r = sum(top r) / total > tau (thesis eq. 2.4)."""
    if total <= 0:
        return 1
    ratio = np.cumsum(eigvals_desc) / total
    hit = np.nonzero(ratio > tau)[0]
    return int(hit[0] + 1) if len(hit) else len(eigvals_desc)


def prefix_scatters(y, a, b):
    """Scatter matrices (about their own mean) of the first i rows of ``y`` for i = a+1..b, (b-a, D, D).

    Running sums of rows and outer products (vectorised over the block), no SVD. ``y`` should be shifted
    near its mean (e.g. minus its first row) so the running sums do not cancel."""
    c1 = y[:a].sum(axis=0)
    c2 = y[:a].T @ y[:a]
    blk = y[a:b]
    s1 = c1 + np.cumsum(blk, axis=0)
    s2 = c2 + np.cumsum(blk[:, :, None] * blk[:, None, :], axis=0)
    n = np.arange(a + 1, b + 1, dtype=np.float64)
    return s2 - s1[:, :, None] * s1[:, None, :] / n[:, None, None]


# ---------------------------------------------------------------------------------------------------
# Segment summaries

def summarise(x, boundaries, components):
    """Per-segment arrays for rows ``boundaries[i]:boundaries[i+1]`` of ``x`` (F, D)."""
    means, bases, vals, diags = [], [], [], []
    for a, b in zip(boundaries[:-1], boundaries[1:]):
        seg = x[a:b]
        m = seg.mean(axis=0)
        z = seg - m
        s = z.T @ z
        w, v = np.linalg.eigh(s)
        w, v = w[::-1][:components], v[:, ::-1][:, :components]
        q = min(components, x.shape[1])
        vals.append(np.pad(np.maximum(w, 0.0), (0, q - len(w))))
        bases.append(np.pad(v, ((0, 0), (0, q - v.shape[1]))))
        means.append(m)
        diags.append(np.diag(s).copy())
    return {
        "boundaries": np.asarray(boundaries, dtype=np.int64),
        "means": np.asarray(means, dtype=np.float32),
        "bases": np.asarray(bases, dtype=np.float32),
        "eigvals": np.asarray(vals, dtype=np.float32),
        "diag": np.asarray(diags, dtype=np.float32),
    }


class Segment:
    """A segment's model restricted to some dims: n, mean, eigenvalues (desc), orthonormal basis U,
    total variance (scatter trace, exact) and the reduced dimension r at ``tau``."""

    __slots__ = ("n", "mean", "vals", "basis", "total", "r", "start", "end")

    def __init__(self, n, mean, factor, total, tau, start=0, end=0):
        g = factor.T @ factor
        w, u = np.linalg.eigh(g)
        keep = w > 1e-12 * max(total, 1e-300)
        w, u = w[keep][::-1], u[:, keep][:, ::-1]
        self.n = n
        self.mean = mean
        self.vals = w
        self.basis = factor @ u / np.sqrt(w)
        self.total = max(float(total), float(w.sum()))
        self.r = reduced_dimension(w, self.total, tau)
        self.start, self.end = start, end

    @property
    def factor(self):
        return self.basis * np.sqrt(self.vals)


def segment_models(features, dims, tau):
    """Segment models of one clip's features restricted to quaternion ``dims`` (None = all)."""
    bnd = features["boundaries"]
    means = features["means"].astype(np.float64)
    bases = features["bases"].astype(np.float64)
    vals = features["eigvals"].astype(np.float64)
    diag = features["diag"].astype(np.float64)
    if dims is not None:
        means, bases, diag = means[:, dims], bases[:, dims], diag[:, dims]
    out = []
    for i in range(len(means)):
        f = bases[i] * np.sqrt(vals[i])
        out.append(Segment(int(bnd[i + 1] - bnd[i]), means[i], f, diag[i].sum(), tau,
                           int(bnd[i]), int(bnd[i + 1])))
    return out


def combined_information(a, b):
    """(E_ra, E_rb): preserved information of the two segments concatenated (either order: the rows
    are the same, so the centred SVD is the same), with each segment's own reduced dimension."""
    c = a.n * b.n / (a.n + b.n)
    dm = a.mean - b.mean
    f = np.concatenate([a.factor, b.factor, np.sqrt(c) * dm[:, None]], axis=1)
    w = np.linalg.eigvalsh(f.T @ f)[::-1]
    total = a.total + b.total + c * float(dm @ dm)
    cum = np.cumsum(w) / total
    return float(cum[min(a.r, len(w)) - 1]), float(cum[min(b.r, len(w)) - 1])


def projection_residual(model, other):
    """Mean squared distance of ``other``'s frames from ``model``'s r-dim hyperplane (through its
    mean), from the summaries: trace((I - UU^T)(S_other + n dm dm^T)) / n."""
    u = model.basis[:, :model.r]
    dm = other.mean - model.mean
    inside = float(np.sum((u.T @ other.factor) ** 2)) + other.n * float(np.sum((u.T @ dm) ** 2))
    total = other.total + other.n * float(dm @ dm)
    return max(total - inside, 0.0) / other.n


def own_residual(model):
    return max(model.total - float(model.vals[:model.r].sum()), 1e-12 * max(model.total, 1e-300)) / model.n


def ppca_mahalanobis(model, other):
    """Average Mahalanobis distance of ``other``'s frames under ``model``'s PPCA Gaussian (thesis eqs.
    2.5-2.8: C = (W W^T + sigma^2 I)/(n-1), sigma^2 the mean discarded eigenvalue)."""
    if model.n < 2:
        return np.inf
    d = len(model.mean)
    r = min(model.r, d - 1)
    lam = model.vals[:r]
    sigma2 = max((model.total - float(lam.sum())) / (d - r), 1e-12 * max(model.total, 1e-300) / d)
    u = model.basis[:, :r]
    dm = other.mean - model.mean
    p = np.sum((u.T @ other.factor) ** 2, axis=1) + other.n * (u.T @ dm) ** 2
    total = other.total + other.n * float(dm @ dm)
    h = float(np.sum(p / np.maximum(lam, sigma2))) + max(total - float(p.sum()), 0.0) / sigma2
    return (model.n - 1) * h / other.n


# ---------------------------------------------------------------------------------------------------
# The technique base shared by pca_svd and ppca

class SegmentTechnique(Technique):
    """features(): segment boundaries + per-segment summaries. search(): segment the query, compare every
    query segment with every library segment, rank clips by their best pair (a distance)."""

    localises = True
    min_query_rows = 8  # a segment model needs a few frames (a quarter second at 30 frames/s)
    components = 48  # eigenpairs stored per segment (capture >99.9% of a segment's variance)
    similarities = ()
    threshold = 0.0

    def segment_rows(self, x, fps):
        raise NotImplementedError

    def features(self, data):
        x, idx = quaternion_frames(data.local)
        bnd = self.segment_rows(x, data.fps)
        feats = summarise(x, bnd, self.components)
        feats["joint_names"] = np.array([data.joint_names[j] for j in idx])
        return feats

    @staticmethod
    def _dims(names, chosen):
        """Quaternion dims of the joints ``chosen`` (names) in a frame laid out as ``names``; None = all."""
        if chosen == names:
            return None
        return np.concatenate([np.arange(4 * names.index(n), 4 * names.index(n) + 4) for n in chosen])

    def pair_distance(self, a, b):
        raise NotImplementedError

    def pair_match(self, a, b, distance):
        return distance <= self.threshold

    def search(self, query, entries, top=10, joints=None):
        data = query.data
        if data.frame_count < self.min_query_rows:
            raise ValueError(f"{self.name}: the query has {data.frame_count} frame(s) at {data.fps:g} frames/s; "
                             f"at least {self.min_query_rows} are needed to model it")
        tau = self.params["tau"]
        qf = self.features(data)
        qnames = [str(n) for n in qf["joint_names"]]
        chosen = qnames
        if joints is not None:
            picked = {data.joint_names[j] for j in self.joint_indices(data, joints)}
            chosen = [n for n in qnames if n in picked]
            if not chosen:
                raise ValueError(f"{self.name}: {joints!r} selects only the root, whose rotation is not used")
        cache = {}
        results = []
        for entry in entries:
            names = [str(n) for n in entry.features["joint_names"]]
            common = [n for n in chosen if n in names]
            if len(common) < len(chosen):
                raise ValueError(f"{self.name}: clip {entry.clip} lacks joint(s) "
                                 f"{', '.join(n for n in chosen if n not in names)}")
            key = tuple(common)
            if key not in cache:
                cache[key] = segment_models(qf, self._dims(qnames, common), tau)
            qs = cache[key]
            ls = segment_models(entry.features, self._dims(names, common), tau)
            best = None
            for a in qs:
                for b in ls:
                    d = self.pair_distance(a, b)
                    if best is None or d < best[0]:
                        best = (d, a, b)
            d, a, b = best
            fm = np.asarray(entry.frame_map)
            results.append(Match(entry.clip, float(d), bool(self.pair_match(a, b, d)),
                                 int(fm[b.start]), int(fm[b.end - 1]), entry.path))
        results.sort(key=lambda m: m.score)
        return results if top is None else results[:top]
