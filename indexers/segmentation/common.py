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

from ..base import Match, Technique, entries_of
from ..entries import frame_range
from ..body_parts import resolve_joints
from ...io_amc.canonical import JOINTS as CMU_JOINTS
from ...io_amc.errors import ParameterError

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


def live_columns(y):
    """``y`` without its all-zero columns, and the full dimension D.

    Frames shifted by their first row have exactly zero columns where a dof never moves (CMU's 1- and
    2-dof joints leave quaternion components at 0; fingers and thumbs are often frozen). Those add zero
    rows and columns to every scatter matrix, i.e. only zero eigenvalues, so the projection errors and
    the PPCA curve are unchanged when they are dropped (the PPCA noise variance still divides by the
    full D - r). Real clips keep about 86 of the 120 dims, and the eigen-decompositions cost (86/120)^3."""
    live = np.any(y != 0, axis=0)
    if live.sum() < 2 or live.all():
        return y, y.shape[1]
    return np.ascontiguousarray(y[:, live]), y.shape[1]


def prefix_scatters(y, a, b):
    """Scatter matrices (about their own mean) of the first i rows of ``y`` for i = a+1..b, (b-a, D, D).

    Running sums of rows and outer products (vectorised over the block), no SVD. ``y`` should be shifted
    near its mean (e.g. minus its first row) so the running sums do not cancel."""
    c1 = y[:a].sum(axis=0)
    c2 = y[:a].T @ y[:a]
    blk = y[a:b]
    s1 = c1 + np.cumsum(blk, axis=0)
    out = blk[:, :, None] * blk[:, None, :]       # one (B, D, D) buffer, updated in place
    np.cumsum(out, axis=0, out=out)
    out += c2
    n = np.arange(a + 1, b + 1, dtype=np.float64)
    out -= s1[:, :, None] * (s1 / n[:, None])[:, None, :]
    return out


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


# largest diagonal term of a query's segment models below which the query counts as not moving:
# identical frames give 5e-27 (rounding); the stillest segment of the 95 shared clips gives 0.64
STILL_VARIANCE = 1e-12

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
        self.require_joints(data, CMU_JOINTS[1:])   # every clip's frame holds the same joints
        if data.frame_count < 2:   # the library skips such a clip with this reason (no silent n/a score)
            raise ParameterError(f"{self.name}: the clip{' ' + data.name if data.name else ''} has "
                                 f"{data.frame_count} frame(s) at {data.fps:g} frames/s; a segment model "
                                 "needs at least 2")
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

    # -- search ------------------------------------------------------------------------------
    def _query_models(self, query, joints):
        """(query segment models, chosen joint names) for a search; checks the query."""
        data = query.data
        if data.frame_count < self.min_query_rows:
            raise ParameterError(f"{self.name}: the query has {data.frame_count} frame(s) at {data.fps:g} frames/s; "
                             f"at least {self.min_query_rows} are needed to model it")
        qf = self.features(data)
        if not np.any(np.asarray(qf["diag"], np.float64) > STILL_VARIANCE):
            raise ParameterError(f"{self.name}: the query does not move (every frame holds the same pose), and "
                                 f"a behaviour without motion has no principal components to compare")
        qnames = [str(n) for n in qf["joint_names"]]
        chosen = qnames
        if joints is not None:
            picked = {data.joint_names[j] for j in self.joint_indices(data, joints)}
            chosen = [n for n in qnames if n in picked]
            if not chosen:
                raise ParameterError(f"{self.name}: {joints!r} selects only the root, whose rotation is not used")
        return segment_models(qf, self._dims(qnames, chosen), self.params["tau"]), chosen

    def _entry_dims(self, entry, chosen):
        names = [str(n) for n in entry.features["joint_names"]]
        missing = [n for n in chosen if n not in names]
        if missing:
            raise ParameterError(f"{self.name}: clip {entry.clip} lacks joint(s) {', '.join(missing)}")
        return self._dims(names, chosen)

    def search(self, query, prepared, top=10, joints=None):
        """Vectorised over the stacked segments of the library (:class:`BehaviourSegments`, made by
        :meth:`prepare`); the same scores and order as :meth:`_search_plain`."""
        if self.params["similarity"] == "information":
            entries = entries_of(prepared)
            return self._search_plain(query, entries, top, joints) if entries else []
        p = self.prepared(prepared, joints)
        entries = p.entries
        if not entries:
            return []
        qs, chosen = self._query_models(query, joints)
        index = p.state if p.state.chosen == chosen else self._segments(entries, chosen)
        dist = np.stack([self.distances(a, index) for a in qs])  # (query segments, library segments)
        dist = np.where(np.isnan(dist), np.inf, dist)
        score, qa, lb = index.best_pairs(dist)
        order = np.argsort(score, kind="stable")
        if top is not None:
            order = order[:top]
        out = []
        for k in order:
            entry, b = entries[k], lb[k]
            d = float(score[k])
            out.append(Match(entry.clip, d, bool(d <= self.threshold),
                             *frame_range(entry, index.start[b], index.end[b] - 1), entry.path))
        return out

    state_depends_on_joints = True

    def build_state(self, entries, joints):
        """The :class:`BehaviourSegments` of ``entries`` for ``joints`` (a body part as in
        :meth:`search`; None = the whole body): every segment stacked, with its own terms."""
        names = [str(n) for n in entries[0].features["joint_names"]]
        chosen = names if joints is None else [names[j] for j in resolve_joints(names, joints)]
        return self._segments(entries, chosen)

    def _segments(self, entries, chosen):
        index = BehaviourSegments([e.features for e in entries], [self._entry_dims(e, chosen) for e in entries],
                                  self.params["tau"])
        index.chosen = list(chosen)
        self.own_terms(index)
        return index

    def distances(self, a, index):
        """Distances from query segment model ``a`` to every segment of ``index`` (vectorised)."""
        raise NotImplementedError

    def own_terms(self, index):
        """Per-segment terms of ``index`` that do not depend on the query (set as attributes)."""

    def _search_plain(self, query, entries, top=10, joints=None):
        """The reference search: every query segment against every library segment, one pair at a time."""
        entries = entries_of(entries)
        tau = self.params["tau"]
        qs, chosen = self._query_models(query, joints)
        results = []
        for entry in entries:
            ls = segment_models(entry.features, self._entry_dims(entry, chosen), tau)
            best = None
            for a in qs:
                for b in ls:
                    d = self.pair_distance(a, b)
                    if np.isnan(d):
                        d = np.inf
                    if best is None or d < best[0]:
                        best = (d, a, b)
            d, a, b = best
            results.append(Match(entry.clip, float(d), bool(self.pair_match(a, b, d)),
                                 *frame_range(entry, b.start, b.end - 1), entry.path))
        results.sort(key=lambda m: m.score)
        return results if top is None else results[:top]


# ---------------------------------------------------------------------------------------------------
# Stacked library segments for the vectorised search

CHUNK = 512  # library segments converted to float64 at a time (bounds the temporary memory)


class BehaviourSegments:
    """Every segment of a list of clips' features, restricted to some dims, stacked into arrays.

    The same quantities as :func:`segment_models` (n, mean, total, the re-orthonormalised leading basis
    ``U`` and eigenvalues up to the largest r, r itself) for all segments at once (one batched eigh of
    the small factor Gram matrices), plus the stored bases (float32, transposed to (s, C, D)) and
    eigenvalues for the segments' role as the "other" set of frames. ``owner``/``first`` map segments to
    clips (each clip's segments are contiguous)."""

    def __init__(self, features, dims, tau):
        means, bases, vals, totals, n, start, end, owner = [], [], [], [], [], [], [], []
        for k, (f, d) in enumerate(zip(features, dims)):
            bnd = np.asarray(f["boundaries"])
            m, b, t = f["means"], f["bases"], f["diag"]
            if d is not None:
                m, b, t = m[:, d], b[:, d], t[:, d]
            means.append(m)
            bases.append(b)
            vals.append(f["eigvals"])
            totals.append(t.astype(np.float64).sum(axis=1))
            n.append(np.diff(bnd))
            start.append(bnd[:-1])
            end.append(bnd[1:])
            owner.append(np.full(len(m), k))
        self.means = np.concatenate(means).astype(np.float64)
        self.bases32 = np.ascontiguousarray(np.concatenate(bases).transpose(0, 2, 1))  # (s, C, D) float32
        self.fvals = np.concatenate(vals).astype(np.float64)
        self.n = np.concatenate(n).astype(np.float64)
        self.start = np.concatenate(start).astype(np.int64)
        self.end = np.concatenate(end).astype(np.int64)
        self.owner = np.concatenate(owner)
        self.first = np.concatenate([[0], np.cumsum([len(m) for m in means])[:-1]]).astype(np.int64)
        self.count, self.dim = self.means.shape
        total = np.concatenate(totals)
        self._models(total, tau)

    def _models(self, total, tau):
        """Batched :class:`Segment` construction: eigh of each factor Gram matrix F^T F (C x C)."""
        s, c, d = self.bases32.shape
        w_all = np.empty((s, c))
        u_all = np.empty((s, c, c))
        for a in range(0, s, CHUNK):
            f = self._factor(a, min(s, a + CHUNK))                 # (k, D, C) float64
            w, u = np.linalg.eigh(np.matmul(f.transpose(0, 2, 1), f))
            w_all[a:a + len(f)], u_all[a:a + len(f)] = w[:, ::-1], u[:, :, ::-1]
        keep = w_all > 1e-12 * np.maximum(total, 1e-300)[:, None]  # descending: kept ones come first
        kept = keep.sum(axis=1)
        w_all = np.where(keep, w_all, 0.0)
        self.total = np.maximum(total, w_all.sum(axis=1))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.cumsum(w_all, axis=1) / self.total[:, None]
        hit = (ratio > tau) & keep
        r = np.where(hit.any(axis=1), np.argmax(hit, axis=1) + 1, kept)
        self.r = np.where(self.total > 0, r, 1)
        rmax = int(max(1, self.r.max()))
        self.vals = w_all[:, :rmax]
        self.U = np.zeros((s, rmax, d))                              # rows: u_j^T, zero beyond r
        for a in range(0, s, CHUNK):
            b = min(s, a + CHUNK)
            f = self._factor(a, b)
            k = min(rmax, c)
            with np.errstate(invalid="ignore", divide="ignore"):
                basis = np.matmul(f, u_all[a:b, :, :k]) / np.sqrt(w_all[a:b, None, :k])
            mask = np.arange(k)[None, :] < self.r[a:b, None]
            self.U[a:b, :k] = np.where(mask[:, :, None], basis.transpose(0, 2, 1), 0.0)

    def _factor(self, a, b):
        """Stored factors F = bases * sqrt(eigvals) of segments a..b-1 as float64 (k, D, C)."""
        return self.bases32[a:b].astype(np.float64).transpose(0, 2, 1) * np.sqrt(self.fvals[a:b, None, :])

    def projections(self, a):
        """For query model ``a`` against every segment: (forward, dm, reverse, dm2) where forward[s, j] =
        |u_aj^T F_s|^2 + n_s (u_aj^T dm)^2 is split as (|u_aj^T F_s|^2, u_aj^T dm); reverse the same with
        the roles swapped (u_sj of the library segment, F_a of the query); dm = mean_s - mean_a."""
        ua = a.basis[:, :a.r]
        fa = a.factor
        dm = self.means - a.mean
        fwd = np.empty((self.count, ua.shape[1]))
        for s in range(0, self.count, CHUNK):
            e = min(self.count, s + CHUNK)
            p = self.bases32[s:e].astype(np.float64) @ ua                # (k, C, r_a)
            fwd[s:e] = np.einsum("kc,kcj->kj", self.fvals[s:e], p * p)
        fwd_m = dm @ ua
        rev = np.empty((self.count, self.U.shape[1]))
        for s in range(0, self.count, CHUNK):
            e = min(self.count, s + CHUNK)
            g = self.U[s:e] @ fa                                          # (k, rmax, C_a)
            rev[s:e] = np.einsum("kjc,kjc->kj", g, g)
        rev_m = np.einsum("kjd,kd->kj", self.U, dm)
        return fwd, fwd_m, rev, rev_m, np.einsum("kd,kd->k", dm, dm)

    def best_pairs(self, dist):
        """Per clip: (score, query segment, library segment) of its best pair, the first one in query-major
        then library order among equal distances (as the plain loop)."""
        best_a = np.argmin(dist, axis=0)
        best = dist[best_a, np.arange(self.count)]
        score = np.minimum.reduceat(best, self.first)
        cand = best == score[self.owner]
        key = np.where(cand, best_a * self.count + np.arange(self.count), np.iinfo(np.int64).max)
        pick = np.minimum.reduceat(key, self.first)
        return score, pick // self.count, pick % self.count
