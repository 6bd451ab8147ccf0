"""Dynamic time warping kernels: whole-clip and subsequence alignment, lower bounds, blocks.

Conventions: the query is the rows (i = 0..n-1), the clip the columns (j = 0..m-1); steps are
(1, 1), (1, 0) and (0, 1); the accumulated cost D[i, j] = C[i, j] + min(D[i-1, j-1], D[i-1, j],
D[i, j-1]).

* whole (thesis, chapter 4): the path runs corner to corner, D[0, 0] = C[0, 0];
* subsequence (open begin and end): the path may start at any column of row 0 and end at any
  column of the last row, D[0, j] = C[0, j]; the answer is min_j D[n-1, j] and backtracking gives
  the columns where the query starts and ends inside the clip.

Rows are computed without a loop over columns: with a_j = min(D[i-1,
j-1], D[i-1, j]) and S_j = C[i, 0] + ... + C[i, j], D[i, j] = S_j + min_{k <= j}(a_k - S_{k-1}):
one cumsum and one minimum.accumulate per row.

Sakoe-Chiba band ``band = r``: whole mode keeps |j - i (m-1)/(n-1)| <= r; subsequence mode keeps
the path within r columns of the diagonal through its own start (|j - s - i| <= r for a path that
starts at column s), computed exactly with one layer per offset.
"""

import heapq

import numpy as np

from ...io_amc.errors import ParameterError


INF = np.inf


# ---------------------------------------------------------------------------- rows

def _row(prev, c, out=None):
    """One row of the recurrence from the previous row ``prev`` and local costs ``c`` (1-D, or
    2-D with independent rows along axis 0); pads of +inf in ``prev`` are fine."""
    a = np.empty_like(prev)
    a[..., :1] = prev[..., :1]
    np.minimum(prev[..., :-1], prev[..., 1:], out=a[..., 1:])
    s = np.cumsum(c, axis=-1, dtype=prev.dtype)
    a[..., 1:] -= s[..., :-1]
    np.minimum.accumulate(a, axis=-1, out=a)
    return np.add(a, s, out=out)


def accumulate(C, subsequence=False, band=None):
    """Accumulated cost matrix D (n, m), float64, by the row method."""
    C = np.asarray(C, dtype=np.float64)
    n, m = C.shape
    if band is not None and subsequence:
        return _accumulate_subsequence_banded(C, int(band)).min(axis=2)
    D = np.full((n, m), INF)
    if band is None:
        D[0] = C[0] if subsequence else np.cumsum(C[0])
        for i in range(1, n):
            _row(D[i - 1], C[i], out=D[i])
        return D
    lo, hi = whole_band(n, m, band)
    D[0, : hi[0]] = np.cumsum(C[0, : hi[0]])
    for i in range(1, n):
        a, b = lo[i], hi[i]
        prev = D[i - 1]
        best = prev[a:b].copy()                       # vertical predecessor
        if a > 0:
            np.minimum(best, prev[a - 1:b - 1], out=best)
        else:
            np.minimum(best[1:], prev[a:b - 1], out=best[1:])
        s = np.cumsum(C[i, a:b])
        best[1:] -= s[:-1]
        np.minimum.accumulate(best, out=best)
        D[i, a:b] = best + s
    return D


def whole_band(n, m, r):
    """Column ranges [lo_i, hi_i) of a Sakoe-Chiba band of half width r about the line from
    (0, 0) to (n-1, m-1) (widened where needed so the corners stay connected)."""
    centre = np.arange(n) * ((m - 1) / (n - 1) if n > 1 else 0.0)
    r = max(float(r), (m - 1) / max(n - 1, 1) / 2.0 if n > 1 else m)
    lo = np.clip(np.ceil(centre - r - 1e-9).astype(int), 0, m - 1)
    hi = np.clip(np.floor(centre + r + 1e-9).astype(int) + 1, 1, m)
    lo[0], hi[-1] = 0, m
    return lo, hi


MAX_BAND_CELLS = 1 << 26  # layers of banded subsequence DTW kept at once (512 MB of float64)


def _band(C, r):
    """The band r as far as a path through C can use it."""
    return min(int(r), max(C.shape) - 1)


def _accumulate_subsequence_banded(C, r):
    """Layers D[i, j, o] (n, m, 2r+1): the best cost of a path ending at (i, j) whose column is
    o - r away from the diagonal through its start. A path cannot drift further than max(n, m) - 1
    from that diagonal, so a wider band is that band; one whose layers would exceed
    MAX_BAND_CELLS is refused."""
    n, m = C.shape
    asked, r = int(r), _band(C, r)
    if n * m * (2 * r + 1) > MAX_BAND_CELLS:
        widest = max(0, (MAX_BAND_CELLS // (n * m) - 1) // 2)
        raise ParameterError(f"band={asked}: banded subsequence DTW of a {n}-row query in a {m}-row clip would keep "
                             f"{n * m * (2 * r + 1) * 8 / 2 ** 30:.1f} GB of costs; use a band of at most {widest} "
                             f"frames (or none)")
    w = 2 * r + 1
    D = np.full((n, m, w), INF)
    D[0, :, r] = C[0]
    for o in range(r + 1, w):                         # horizontal steps on row 0
        D[0, 1:, o] = C[0, 1:] + D[0, :-1, o - 1]
    for i in range(1, n):
        a = np.full((m, w), INF)
        a[1:] = D[i - 1, :-1]                           # diagonal keeps the offset
        np.minimum(a[:, :-1], D[i - 1, :, 1:], out=a[:, :-1])   # vertical: offset - 1
        for o in range(w):
            cur = a[:, o].copy()
            if o:
                np.minimum(cur[1:], D[i, :-1, o - 1], out=cur[1:])   # horizontal: offset + 1
            D[i, :, o] = C[i] + cur
    return D


def backtrack(D, subsequence=False, end=None):
    """Warping path [(i, j), ...] from (0, start) to (n-1, end) through D (ties: diagonal, then
    vertical, then horizontal). Whole mode ends at the corner; subsequence mode at argmin of the
    last row unless ``end`` is given."""
    n, m = D.shape
    i = n - 1
    j = m - 1 if not subsequence else (int(np.argmin(D[-1])) if end is None else end)
    path = [(i, j)]
    while i > 0 or (j > 0 and not subsequence):
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            d, v, h = D[i - 1, j - 1], D[i - 1, j], D[i, j - 1]
            if d <= v and d <= h:
                i, j = i - 1, j - 1
            elif v <= h:
                i -= 1
            else:
                j -= 1
        path.append((i, j))
    return path[::-1]


def backtrack_banded(C, r):
    """(cost, path) of banded subsequence DTW, backtracking through the offset layers."""
    L = _accumulate_subsequence_banded(np.asarray(C, np.float64), r)
    n, m, w = L.shape
    r = (w - 1) // 2   # the band as far as a path can use it (_band)
    j, o = np.unravel_index(int(np.argmin(L[-1])), (m, w))
    cost = float(L[-1, j, o])
    i, path = n - 1, [(n - 1, int(j))]
    while not (i == 0 and o == r):
        best, move = INF, None
        if i > 0 and j > 0:
            best, move = L[i - 1, j - 1, o], (i - 1, j - 1, o)
        if i > 0 and o + 1 < w and L[i - 1, j, o + 1] < best:
            best, move = L[i - 1, j, o + 1], (i - 1, j, o + 1)
        if j > 0 and o > 0 and L[i, j - 1, o - 1] < best:
            best, move = L[i, j - 1, o - 1], (i, j - 1, o - 1)
        i, j, o = move
        path.append((int(i), int(j)))
    return cost, path[::-1]


def dtw(C, subsequence=False, band=None):
    """(cost, path) for the local cost matrix C."""
    if subsequence and band is not None:
        return backtrack_banded(C, int(band))
    D = accumulate(C, subsequence, band)
    path = backtrack(D, subsequence)
    i, j = path[-1]
    return float(D[i, j]), path


def warp_counts(path):
    """(vertical steps, horizontal steps, path length): the inputs of the thesis's regression."""
    p = np.asarray(path)
    step = np.diff(p, axis=0)
    vertical = int(np.sum((step[:, 0] == 1) & (step[:, 1] == 0)))
    horizontal = int(np.sum((step[:, 0] == 0) & (step[:, 1] == 1)))
    return vertical, horizontal, len(p)


def fit_warp_regression(rows, relevant, y_pos=0.0, y_neg=100.0):
    """Thesis section 4.1: least squares x = A \\ B with A = [score, warp along the query, warp
    along the clip, match length, 1] per (query, clip) and B = y_pos (relevant) or y_neg."""
    A = np.asarray(rows, dtype=np.float64)
    B = np.where(np.asarray(relevant, bool), y_pos, y_neg)
    return np.linalg.lstsq(A, B, rcond=None)[0]


# ---------------------------------------------------------------------------- blocks

class Blocks:
    """A library packed for fast search: clips sorted by length and grouped into blocks of
    similar length; each block is one (clips x padded length) grid of per-frame operands, so a
    block's local costs are one matrix product and its DP runs clip by clip along axis 1 (no
    path can cross from one clip into the next)."""

    def __init__(self, lengths, operands_of, max_cells=1 << 16, min_fill=0.8):
        order = np.argsort(-np.asarray(lengths), kind="stable")
        self.blocks = []
        group = []
        for k in order:
            if group:
                width = lengths[group[0]]
                if lengths[k] < min_fill * width or width * (len(group) + 1) > max_cells:
                    self._add(group, lengths, operands_of)
                    group = []
            group.append(int(k))
        if group:
            self._add(group, lengths, operands_of)

    def _add(self, group, lengths, operands_of):
        width = int(lengths[group[0]])
        parts = []
        for k in group:
            ops = operands_of(k)                              # tuple of (F, d) arrays
            parts.append([np.pad(o, ((0, width - len(o)), (0, 0)), mode="edge") for o in ops])
        ops = tuple(np.ascontiguousarray(np.concatenate([p[t] for p in parts])) for t in range(len(parts[0])))
        lens = np.array([lengths[k] for k in group])
        self.blocks.append((np.array(group), lens, width, ops))

    def attach_bounds(self, fn):
        """Add to every block the bound operands ``fn(ops)`` (rows as the block's)."""
        self.blocks = [b[:4] + (bound_operands(fn(b[3])),) for b in self.blocks]

    @property
    def nbytes(self):
        return sum(o.nbytes for b in self.blocks for o in b[3]) + sum(b[4].nbytes for b in self.blocks if len(b) > 4)


def _dp_last_row(c, limit):
    """Last DP row of subsequence DTW for each clip of a (n, clips, width) cost grid, abandoning
    clips whose row minimum reaches ``limit`` (rows never get cheaper): (alive indices, rows)."""
    n = len(c)
    row = c[0].copy()
    alive = np.arange(c.shape[1])
    for i in range(1, n):
        row = _row(row, c[i, alive])
        if i % 8 == 0 and np.isfinite(limit):
            ok = row.min(axis=1) < limit
            if not ok.all():
                row, alive = row[ok], alive[ok]
                if not len(alive):
                    break
    return alive, row


def subsequence_search(blocks, local_cost, n, top=10, pad_cost=1e4, tolerance=1e-3, slack=0.0,
                       clip_bounds=None):
    """Subsequence DTW of an n-frame query over every clip of ``blocks``.

    ``local_cost(ops)`` returns the (n, clips * width) float32 local costs of a block's operands.
    Returns {clip index: (cost, end column)} for every clip when ``top`` is None, else for the
    clips that may be among the ``top`` best. A clip is skipped only when it provably costs more
    than the top-th best found so far: by ``clip_bounds`` (one array per block of lower bounds
    on each clip's DTW cost, computed without its local costs; blocks are visited in the order of
    their smallest bound), by sum_i min_j C[i, j], or by a partial row minimum (rows of
    subsequence DTW never get cheaper). ``slack`` bounds the float32 error of a path cost: clips
    within twice that (and a relative ``tolerance``) of the top-th best are kept for exact
    rescoring."""
    best = []                                   # max-heap (negated) of the top costs so far
    out = {}

    def bound():
        return -best[0] * (1 + tolerance) + 2 * slack + 1e-6 if top is not None and len(best) >= top else INF

    order = range(len(blocks.blocks))
    if clip_bounds is not None and top is not None:
        order = np.argsort([b.min() for b in clip_bounds], kind="stable")
    for b in order:
        idx, lens, width, ops = blocks.blocks[b][:4]
        limit = bound()
        if clip_bounds is not None and np.isfinite(limit):
            keep = np.nonzero(clip_bounds[b] < limit)[0]
            if not len(keep):
                continue
            if len(keep) < len(idx):
                ops = tuple(o.reshape(len(idx), width, -1)[keep].reshape(len(keep) * width, -1) for o in ops)
                idx, lens = idx[keep], lens[keep]
        pad = np.arange(width)[None, :] >= lens[:, None]
        c = local_cost(ops).reshape(n, len(idx), width)
        if pad.any():
            c[:, pad] = pad_cost
        if np.isfinite(limit):
            lower = c.min(axis=2).sum(axis=0)
            keep = np.nonzero(lower < limit)[0]
            if not len(keep):
                continue
            if len(keep) < len(idx):
                c, idx, lens, pad = c[:, keep], idx[keep], lens[keep], pad[keep]
        alive, row = _dp_last_row(c, limit)
        if not len(alive):
            continue
        row[pad[alive]] = INF
        ends = np.argmin(row, axis=1)
        costs = row[np.arange(len(alive)), ends]
        for a, cost, end in zip(alive, costs, ends):
            out[int(idx[a])] = (float(cost), int(end))
            if top is not None:
                if len(best) < top:
                    heapq.heappush(best, -float(cost))
                elif cost < -best[0]:
                    heapq.heapreplace(best, -float(cost))
    if top is not None and len(best) >= top:
        limit = bound()
        out = {k: v for k, v in out.items() if v[0] <= limit}
    return out


def projection_basis(rows, rank):
    """Orthonormal (d, rank) basis of the leading principal directions of ``rows`` (any
    orthonormal basis gives a valid lower bound ||P (x - y)|| <= ||x - y||; principal directions
    make it tight)."""
    x = np.asarray(rows, np.float64)
    x = x - x.mean(axis=0)
    vals, vecs = np.linalg.eigh(x.T @ x)
    return vecs[:, ::-1][:, :rank].astype(np.float32)


def bound_operands(f):
    """Right operand [f, 1, |f|^2] so that [-2 g, |g|^2, 1] @ it.T = |g - f|^2 in one product."""
    f = np.asarray(f, np.float32)
    sq = np.einsum("ij,ij->i", f.astype(np.float64), f.astype(np.float64))[:, None]
    return np.concatenate([f, np.ones((len(f), 1), np.float32), sq.astype(np.float32)], axis=1)


def bound_query(g):
    g = np.asarray(g, np.float32)
    sq = np.einsum("ij,ij->i", g.astype(np.float64), g.astype(np.float64))[:, None]
    return np.concatenate([-2.0 * g, sq.astype(np.float32), np.ones((len(g), 1), np.float32)], axis=1)


def clip_lower_bounds(blocks, left, to_cost, n, row_weights=None):
    """Per block, a lower bound on each clip's subsequence DTW cost: sum over query rows of
    r_i to_cost(min over the clip's frames of |g_i - f_j|^2), from the blocks' bound operands
    (r_i = ``row_weights``, 1 if None)."""
    r = None if row_weights is None else np.asarray(row_weights, np.float64)[:, None]
    out = []
    for idx, lens, width, ops, right in blocks.blocks:
        v = np.matmul(left, right.T).reshape(n, len(idx), width)
        pad = np.arange(width)[None, :] >= lens[:, None]
        if pad.any():
            v[:, pad] = np.inf
        low = to_cost(np.maximum(v.min(axis=2), 0.0))
        out.append((low if r is None else low * r).sum(axis=0))
    return out


# ---------------------------------------------------------------------------- frame weights

WEIGHT_LAG = 1.0 / 15.0      # seconds: a frame's speed is its pose change from t - lag to t + lag
WEIGHT_SMOOTH = 0.27         # seconds: half width of the moving mean over the speed
WEIGHT_FLOOR = 0.05          # share of the query's mean speed every frame keeps (still poses count)


def motion_weights(frame_cost, n, fps):
    """Row weights of a query from its motion energy, mean 1.

    ``frame_cost(a, b)`` is the technique's own local cost between query frames a[t] and b[t].
    A frame's speed is the cost between the poses WEIGHT_LAG seconds before and after it; the
    speed is averaged over +-WEIGHT_SMOOTH seconds (so the still poses just before and after a
    movement, e.g. the crouch of a jump, share its weight), WEIGHT_FLOOR of the mean is added
    and the weights are scaled to mean 1, so a normalised score (cost / query frames) stays on
    the scale of the unweighted one and one threshold serves every query. A query that does not
    move at all gets equal weights."""
    if n < 2:
        return np.ones(n)
    k = max(1, int(round(WEIGHT_LAG * fps)))
    h = max(1, int(round(WEIGHT_SMOOTH * fps)))
    i = np.arange(n)
    speed = np.asarray(frame_cost(np.clip(i - k, 0, n - 1), np.clip(i + k, 0, n - 1)), np.float64)
    c = np.concatenate([[0.0], np.cumsum(speed)])
    lo, hi = np.clip(i - h, 0, n), np.clip(i + h + 1, 0, n)
    smooth = (c[hi] - c[lo]) / (hi - lo)
    mean = smooth.mean()
    if not np.isfinite(mean) or mean <= 1e-12:
        return np.ones(n)
    w = smooth + WEIGHT_FLOOR * mean
    return w / w.mean()


# ---------------------------------------------------------------------------- technique base

WEIGHTINGS = ("motion", "none")


def _row_weighted(local_cost, r):
    """The block local costs of ``local_cost`` with row i multiplied by r[i] (float32)."""
    def cost(ops):
        c = local_cost(ops)
        c *= r[:, None]
        return c
    cost.ops = getattr(local_cost, "ops", None)
    return cost


def whole_row(cost, path):
    """Regression inputs of a whole-clip alignment: [mean cost along the path (the thesis's
    global warp cost GC), vertical steps / length, horizontal steps / length, length / query
    rows, 1]."""
    v, h, p = warp_counts(path)
    n = path[-1][0] + 1
    return np.array([cost / p, v / p, h / p, p / n, 1.0])


def most_active_window(positions, n):
    """First row of the ``n``-row window with the largest summed joint speed (mean over joints
    of the distance each joint moves from one row to the next; the first such window on ties)."""
    p = np.asarray(positions, np.float64)
    if len(p) <= n:
        return 0
    speed = np.linalg.norm(np.diff(p, axis=0), axis=2).mean(axis=1)  # row t -> t + 1
    c = np.concatenate([[0.0], np.cumsum(speed)])
    sums = c[n - 1:] - c[: len(c) - n + 1]  # steps inside rows a .. a + n - 1
    return int(np.argmax(sums))
