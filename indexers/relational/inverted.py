"""F-segments, inverted lists and the three ways to match a query's feature sequence.

A clip's frames carry one feature code each (uint64, bit i = feature i). Its F-segments are the
maximal runs of equal codes; the clip becomes the sequence of its segment codes. A library is
the concatenation of its clips' segment sequences (``FSegmentIndex``), with the clip of every
segment kept aside so that no match crosses from one clip into the next.

* Exact hits (the thesis's eq. 3.1): positions k where the query's segment codes v_0..v_N occur
  consecutively, H = intersection over n of (L(v_n) - n), computed iteratively as
  L^0 = L(v_0) + 1, L^(n+1) = (L^n & L(v_(n+1))) + 1, H = L^N - (N + 1).
* Fuzzy hits: each query element is a (value, mask) pair, a library segment matches it when they
  agree on the mask's bits. Consecutive library segments that match the same element form one
  group (Müller's adaptive fuzzy hits); consecutive query elements must be disjoint (admissible).
* Ranked: subsequence DTW of the query's segment sequence against the library's, local cost the
  fraction of cared bits that differ; score = accumulated cost / number of query segments (0 is
  a perfect match, lower is better), one best location per clip. ``dtw`` is the plain full
  computation; ``dtw_top`` returns the same top k (same clips, scores, locations; ties by clip
  number) touching only what can beat the running k-th cost: bounds from the inverted lists,
  segments that no query row matches within K as walls, per-island bounds and DTW with early
  abandoning. Costs are whole numbers of differing bits (times integer weights), so every
  comparison and sum is exact.
"""

import numpy as np
from ...io_amc.errors import ParameterError

_POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def popcount(x):
    """Set bits of every uint64 in ``x``."""
    x = np.ascontiguousarray(x, dtype=np.uint64)
    return _POPCOUNT8[x.view(np.uint8)].reshape(x.shape + (8,)).sum(axis=-1, dtype=np.int64)


def segment(codes):
    """F-segments of a code sequence: (start rows, codes) of its maximal runs."""
    codes = np.asarray(codes, dtype=np.uint64)
    if len(codes) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint64)
    starts = np.concatenate([[0], np.flatnonzero(codes[1:] != codes[:-1]) + 1]).astype(np.int64)
    return starts, codes[starts]


def _ranges(starts, stops):
    """Concatenation of arange(s, e) for each pair, vectorised."""
    lengths = stops - starts
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(starts - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    return offsets + np.arange(total)


_POPCOUNT16 = (_POPCOUNT8[:, None] + _POPCOUNT8[None, :]).reshape(-1)  # index = high byte * 256 + low


def hamming(query, codes, mask):
    """(N, m) uint8 Hamming distances on the bits of ``mask`` between query codes and library
    codes: XOR, then a 16-bit popcount table per 16-bit chunk in use."""
    x = (np.asarray(query, dtype=np.uint64)[:, None] ^ np.asarray(codes, dtype=np.uint64)[None, :]) & np.uint64(mask)
    chunks = np.ascontiguousarray(x, dtype="<u8").view("<u2").reshape(x.shape + (4,))
    out = _POPCOUNT16[chunks[..., 0]]
    for k in range(1, max(1, (int(mask).bit_length() + 15) // 16)):
        out += _POPCOUNT16[chunks[..., k]]
    return out


def _integral(weights):
    """True when every cost is a whole number (no weights, or integer weights): sums are exact."""
    return weights is None or np.issubdtype(np.asarray(weights).dtype, np.integer)


def _weighted(bits, weights):
    """Float costs: bits, times a per-row weight when given (the same products on every path)."""
    cost = bits.astype(np.float64)
    if weights is not None:
        cost *= np.asarray(weights, dtype=np.float64)[:, None]
    return cost


_BALLS = {}


def hamming_ball(mask, radius):
    """XOR patterns of up to ``radius`` of the mask's bits, and how many bits each flips.
    Cached per (mask, radius)."""
    mask, radius = int(mask), int(radius)
    if (mask, radius) not in _BALLS:
        from itertools import combinations
        bits = [1 << b for b in range(64) if (mask >> b) & 1]
        pats, rad = [0], [0]
        for r in range(1, min(radius, len(bits)) + 1):
            for c in combinations(bits, r):
                pats.append(sum(c))
                rad.append(r)
        _BALLS[mask, radius] = (np.array(pats, dtype=np.uint64), np.array(rad, dtype=np.uint8))
    return _BALLS[mask, radius]


def _dtw_groups(row_cost, n_q, first, cmax):
    """Last row of the subsequence-DTW accumulated cost over columns split into groups (``first``
    marks each group's first column; a path never crosses groups) and the column where each best
    path starts. ``row_cost(i)`` gives query row i's float costs over the columns; ``cmax`` bounds
    them. Steps (1,0), (0,1), (1,1); one numpy pass per query row."""
    m = len(first)
    idx = np.arange(m)
    starts = np.flatnonzero(first)
    longest = int(np.diff(np.append(starts, m)).max())
    big = 4.0 * (n_q + longest + 1) * max(1.0, float(cmax))  # > any in-group spread
    offset = (np.cumsum(first) - 1) * big  # makes one running minimum restart at every group
    prev = np.array(row_cost(0), dtype=np.float64)
    pstart = idx.copy()
    left = np.empty(m)
    lstart = np.zeros(m, dtype=np.int64)
    for i in range(1, n_q):
        d = row_cost(i)
        # a_j = min(c[i-1, j-1], c[i-1, j]), no diagonal step into a group's first column
        left[1:] = prev[:-1]
        left[first] = np.inf
        lstart[1:] = pstart[:-1]
        use_left = left < prev
        a = np.where(use_left, left, prev)
        astart = np.where(use_left, lstart, pstart)
        # c[i, j] = S_j + min over k <= j in the group of (a_k - S_(k-1)), S the running sum of d
        s = np.cumsum(d)
        v = a - s + d - offset
        run = np.minimum.accumulate(v)
        arg = np.maximum.accumulate(np.where(v <= run, idx, 0))
        prev = a[arg] + (s - s[arg] + d[arg])  # recomputed without the offsets
        pstart = astart[arg]
    return prev, pstart


def _dtw_pruned(cost, first, rest, can):
    """Subsequence-DTW final costs over island columns (``first`` marks each island's first
    column; paths stay inside islands), without start tracking and with early abandoning: after
    each query row i an island g is dropped unless ``can(b, g)``, b its cheapest accumulated cost
    plus ``rest[i, g]`` (a lower bound of the later rows' costs). Returns (positions of the
    surviving columns, their final costs); with integer costs these equal the full computation's."""
    n_q, m = cost.shape
    pos = np.arange(m)
    island = np.cumsum(first) - 1
    starts = np.flatnonzero(first)
    lengths = np.diff(np.append(starts, m))
    integer = cost.dtype.kind == "i"  # exact costs: integer arithmetic, faster scans
    cmax = max(1, int(np.ceil(cost.max())))
    big = 4 * (n_q + int(lengths.max()) + 1) * cmax  # > any in-island spread
    if integer:  # int32 when every intermediate fits, else int64
        dt = np.int32 if len(starts) * big + 2 * m * n_q * cmax < 2 ** 31 - 1 else np.int64
        cost = cost.astype(dt, copy=False)
        off, wall = island.astype(dt) * dt(big), dt(big)
    else:
        dt = np.float64
        off, wall = island * float(big), np.inf  # island numbers only grow, also after dropping some
    prev = cost[0].copy()
    at = starts
    for i in range(n_q):
        if i:
            d = cost[i] if len(pos) == m else cost[i, pos]
            a = np.empty_like(prev)
            a[1:] = prev[:-1]
            a[at] = wall  # no diagonal step into an island
            np.minimum(a, prev, out=a)  # a_j = min(c[i-1, j-1], c[i-1, j])
            s = np.cumsum(d, dtype=dt)
            a -= s
            a += d
            a -= off
            np.minimum.accumulate(a, out=a)  # min over k <= j in the island of a_k - S_(k-1)
            a += off
            a += s
            prev = a
        if i < n_q - 1:
            g = island[pos[at]]
            ok = can(np.minimum.reduceat(prev, at) + rest[i, g], g)
            if not ok.all():
                if not ok.any():
                    return pos[:0], prev[:0]
                keep = np.repeat(ok, lengths)
                pos, prev, off, lengths = pos[keep], prev[keep], off[keep], lengths[ok]
                at = np.append(0, np.cumsum(lengths)[:-1])
    return pos, prev


def _best_per_clip(final, start, clip, cols, start_cols=None):
    """Per clip present in ``clip`` (non-decreasing): (clip, best final cost, first segment, last
    segment) of its first column reaching the minimum. ``cols`` maps final's positions to
    segments, ``start_cols`` (default ``cols``) the start positions."""
    new = np.r_[True, clip[1:] != clip[:-1]]
    bounds = np.flatnonzero(new)
    best = np.minimum.reduceat(final, bounds)
    run = np.cumsum(new) - 1
    at = np.flatnonzero(final <= best[run])
    _, firsts = np.unique(run[at], return_index=True)
    ends = at[firsts]
    return clip[ends], final[ends], (cols if start_cols is None else start_cols)[start[ends]], cols[ends]


class _CodeTable:
    """Distances of the query codes to the library's distinct codes, filled in as segments are
    read (a million-frame library holds far more codes than one query visits): ``bits(cols)``
    (N, len(cols)) uint8, ``colmin(cols)`` each segment's cheapest (weighted) query row."""

    def __init__(self, index, query, mask, weights):
        self.index, self.query, self.mask, self.weights = index, query, mask, weights
        n_u = len(index.ucodes)
        self.table = np.zeros((len(query), n_u), dtype=np.uint8)
        self.low = np.zeros(n_u)
        self.known = np.zeros(n_u, dtype=bool)
        if n_u * len(query) <= len(index.codes):  # few distinct codes: all of them at once
            self._fill(np.arange(n_u))

    def _fill(self, inv):
        need = inv[~self.known[inv]]
        if len(need):
            need = np.unique(need) if len(need) < len(self.known) else np.flatnonzero(~self.known)
            bits = hamming(self.query, self.index.ucodes[need], self.mask)
            self.table[:, need] = bits
            self.low[need] = _weighted(bits, self.weights).min(axis=0)
            self.known[need] = True

    def bits(self, cols, inv=None):
        inv = self.index.uinverse[cols] if inv is None else inv
        self._fill(inv)
        return self.table[:, inv]

    def colmin(self, inv):
        self._fill(inv)
        return self.low[inv]


class FSegmentIndex:
    """The segment sequences of many clips, concatenated, with their inverted lists.

    ``codes`` (M,) segment codes; ``clip`` (M,) clip number of each segment; ``offsets`` (C+1,)
    first segment of each clip; ``rows`` (M,) first feature row of each segment inside its clip;
    ``ends`` (M,) its last row. Inverted lists: ``order`` sorts the segments by (code, position),
    ``ucodes`` are the distinct codes and ``ubounds`` their ranges in ``order``.
    """

    def __init__(self, seg_codes, seg_rows, frames):
        seg_codes = [np.asarray(c, dtype=np.uint64) for c in seg_codes]
        seg_rows = [np.asarray(r, dtype=np.int64) for r in seg_rows]
        counts = np.array([len(c) for c in seg_codes], dtype=np.int64)
        self.n_clips = len(seg_codes)
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.codes = np.concatenate(seg_codes) if seg_codes else np.zeros(0, dtype=np.uint64)
        self.rows = np.concatenate(seg_rows) if seg_rows else np.zeros(0, dtype=np.int64)
        self.clip = np.repeat(np.arange(self.n_clips, dtype=np.int64), counts)
        self.first = np.zeros(len(self.codes), dtype=bool)
        self.first[self.offsets[:-1][counts > 0]] = True
        nxt = np.empty(len(self.codes), dtype=np.int64)
        nxt[:-1] = self.rows[1:] - 1
        last = self.offsets[1:][counts > 0] - 1
        nxt[last] = np.asarray(frames, dtype=np.int64)[counts > 0] - 1
        self.ends = nxt
        self.order = np.argsort(self.codes, kind="stable")
        sorted_codes = self.codes[self.order]
        self.ucodes, ustarts = np.unique(sorted_codes, return_index=True)
        self.ubounds = np.append(ustarts, len(sorted_codes)).astype(np.int64)
        self.uinverse = np.searchsorted(self.ucodes, self.codes)
        self._masked = {}

    @classmethod
    def from_arrays(cls, clips_codes):
        """From per-clip frame code arrays (segments them first)."""
        segs = [segment(c) for c in clips_codes]
        return cls([s[1] for s in segs], [s[0] for s in segs], [len(c) for c in clips_codes])

    def __len__(self):
        return len(self.codes)

    # --- inverted lists ---------------------------------------------------------------------
    def inverted_list(self, value):
        """L(v): sorted positions of the segments whose code is ``value``."""
        u = np.searchsorted(self.ucodes, np.uint64(value))
        if u >= len(self.ucodes) or self.ucodes[u] != np.uint64(value):
            return np.zeros(0, dtype=np.int64)
        return self.order[self.ubounds[u]:self.ubounds[u + 1]]

    def matching(self, value, mask):
        """Sorted positions of the segments that agree with ``value`` on the bits of ``mask``."""
        value, mask = np.uint64(value), np.uint64(mask)
        u = np.flatnonzero(((self.ucodes ^ value) & mask) == 0)
        return np.sort(self.order[_ranges(self.ubounds[u], self.ubounds[u + 1])])

    def masked(self, mask):
        """The index of the same clips seen through ``mask``: codes & mask, runs merged."""
        mask = np.uint64(mask)
        if mask not in self._masked:
            codes = self.codes & mask
            keep = self.first.copy()
            keep[1:] |= codes[1:] != codes[:-1]
            pos = np.flatnonzero(keep)
            counts = np.bincount(self.clip[pos], minlength=self.n_clips)
            splits = np.cumsum(counts)[:-1]
            frames = np.zeros(self.n_clips, dtype=np.int64)
            has = self.offsets[1:] > self.offsets[:-1]
            frames[has] = self.ends[self.offsets[1:][has] - 1] + 1
            self._masked[mask] = FSegmentIndex(np.split(codes[pos], splits), np.split(self.rows[pos], splits), frames)
        return self._masked[mask]

    # --- exact and fuzzy hits -------------------------------------------------------------------
    def exact_hits(self, query):
        """Exact hits of the segment code sequence ``query`` (eq. 3.1): positions k of the first
        matching segment, each hit lying inside one clip."""
        query = np.asarray(query, dtype=np.uint64)
        if len(query) == 0:
            return np.zeros(0, dtype=np.int64)
        level = self.inverted_list(query[0]) + 1
        for v in query[1:]:
            if len(level) == 0:
                break
            level = np.intersect1d(level, self.inverted_list(v), assume_unique=True) + 1
        hits = level - len(query)
        if len(hits):
            hits = hits[self.clip[hits] == self.clip[hits + len(query) - 1]]
        return hits

    def fuzzy_hits(self, values, masks):
        """Fuzzy hits of (value, mask) elements: (first segment, last segment) of each hit.

        Library segments are grouped greedily: group n is the maximal run of consecutive segments
        that agree with element n on its mask; a hit starts where a group for element 0 starts
        and ends with the last segment of the group for the last element, inside one clip.
        """
        values = np.asarray(values, dtype=np.uint64)
        masks = np.broadcast_to(np.asarray(masks, dtype=np.uint64), values.shape)
        for n in range(len(values) - 1):
            both = masks[n] & masks[n + 1]
            if ((values[n] ^ values[n + 1]) & both) == 0:
                raise ParameterError(f"fuzzy query not admissible: elements {n} and {n + 1} can match "
                                 "the same segment; merge them or make them disjoint")
        empty = np.zeros(0, dtype=np.int64)
        if len(values) == 0:
            return empty, empty
        pos = None
        for n, (v, m) in enumerate(zip(values, masks)):
            t = self.matching(v, m)
            brk = np.ones(len(t), dtype=bool)
            brk[1:] = (np.diff(t) != 1) | self.first[t[1:]]
            run = np.cumsum(brk) - 1
            run_last = t[np.append(np.flatnonzero(brk)[1:] - 1, len(t) - 1)] if len(t) else t
            if n == 0:
                start = t[brk]
                pos = start
            else:
                ok = (pos < len(self.codes))
                pos, start = pos[ok], start[ok]
                ok = ~self.first[pos]
                i = np.searchsorted(t, pos)
                ok &= i < len(t)
                ok[ok] &= t[i[ok]] == pos[ok]
                pos, start = pos[ok], start[ok]
            if len(pos) == 0:
                return empty, empty
            end = run_last[run[np.searchsorted(t, pos)]]
            pos = end + 1
        return start, end

    # --- ranked ---------------------------------------------------------------------------------
    def code_bits(self, query, mask, codes):
        """(N, len(codes)) uint8 number of the mask's bits in which query segment n and each
        library code differ (16-bit popcount tables)."""
        return hamming(np.asarray(query, dtype=np.uint64), np.asarray(codes, dtype=np.uint64), mask)

    def local_costs(self, query, mask, weights=None):
        """(N, U) fraction of the mask's bits in which query segment n and distinct library code u
        differ, optionally times a per-query-segment weight."""
        care = max(int(popcount(np.array([np.uint64(mask)]))[0]), 1)
        return _weighted(self.code_bits(query, mask, self.ucodes), weights) / care

    def dtw(self, query, mask, weights=None, clips=None):
        """Subsequence DTW (open begin and end, steps (1,0), (0,1), (1,1)) of the query's segment
        codes against every clip (or the clip numbers ``clips``) at once. Returns per clip of the
        index (cost / N, first segment, last segment); inf and -1 for clips without segments or
        not evaluated. This is the plain full computation the pruned search is checked against."""
        query = np.asarray(query, dtype=np.uint64)
        score = np.full(self.n_clips, np.inf)
        first_seg = np.full(self.n_clips, -1, dtype=np.int64)
        last_seg = np.full(self.n_clips, -1, dtype=np.int64)
        if len(self.codes) == 0 or len(query) == 0:
            return score, first_seg, last_seg
        care = max(int(popcount(np.array([np.uint64(mask)]))[0]), 1)
        cost = _weighted(self.code_bits(query, mask, self.ucodes), weights)  # in bits: exact sums when unweighted
        if clips is None:
            cols = np.arange(len(self.codes))
        else:
            clips = np.unique(np.asarray(clips, dtype=np.int64))
            cols = _ranges(self.offsets[clips], self.offsets[clips + 1])
        if len(cols) == 0:
            return score, first_seg, last_seg
        c, s, f, l = self._dtw_bits(query, cost, cols, self._cmax(mask, weights))
        score[c], first_seg[c], last_seg[c] = s / (len(query) * care), f, l
        return score, first_seg, last_seg

    def _cmax(self, mask, weights):
        care = int(popcount(np.array([np.uint64(mask)]))[0])
        return care * (float(np.max(weights)) if weights is not None and len(weights) else 1.0)

    def _dtw_bits(self, query, cost, cols, cmax):
        """DTW of whole clips given by their columns ``cols`` (in order), ``cost`` (N, U) per
        distinct code: (clips, accumulated cost, first segment, last segment)."""
        inv = self.uinverse[cols]
        first = self.first[cols].copy()
        first[0] = True
        final, start = _dtw_groups(lambda i: cost[i][inv], len(query), first, cmax)
        return _best_per_clip(final, start, self.clip[cols], cols)

    def clip_codes(self):
        """Distinct (clip, code) pairs: (clip numbers, code ids, first pair of each clip)."""
        if getattr(self, "_pairs", None) is None:
            key = np.unique(self.clip * len(self.ucodes) + self.uinverse)
            pc, pu = key // max(len(self.ucodes), 1), key % max(len(self.ucodes), 1)
            self._pairs = (pc, pu, np.searchsorted(pc, np.arange(self.n_clips + 1)))
        return self._pairs

    def lower_bounds(self, query, mask, weights=None):
        """Per clip, a lower bound of its DTW score: every query segment is matched to at least one
        of the clip's segments, so sum over n of the cheapest of the clip's codes, / N."""
        query = np.asarray(query, dtype=np.uint64)
        lb = np.full(self.n_clips, np.inf)
        pc, pu, starts = self.clip_codes()
        if len(pc) == 0 or len(query) == 0:
            return lb
        cost = self.local_costs(query, mask, weights)
        has = np.flatnonzero(starts[1:] > starts[:-1])
        total = np.zeros(len(has))
        for row in cost:
            total += np.minimum.reduceat(row[pu], starts[has])
        lb[has] = total / len(query)
        return lb

    def codes_clips(self):
        """Inverted lists at clip level: the clips holding distinct code u are
        ``clips[bounds[u]:bounds[u + 1]]`` (sorted)."""
        if getattr(self, "_code_clips", None) is None:
            pc, pu, _ = self.clip_codes()
            order = np.argsort(pu, kind="stable")
            self._code_clips = (pc[order], np.searchsorted(pu[order], np.arange(len(self.ucodes) + 1)))
        return self._code_clips

    def near_codes(self, query, mask, radius=1):
        """Library codes within Hamming distance ``radius`` of each query code on the mask's bits,
        by looking up every code of the Hamming ball in the distinct codes: (query row, distinct
        code id, distance) triples, and the radius."""
        query = np.asarray(query, dtype=np.uint64)
        pats, rad = hamming_ball(mask, radius)
        outside = getattr(self, "_outside", None)
        if outside is None:
            outside = self._outside = np.bitwise_or.reduce(self.ucodes) if len(self.ucodes) else np.uint64(0)
        if int(outside) & ~int(mask) or len(pats) * 4 > len(self.ucodes):
            # library bits outside the mask, or a ball bigger than the library: measure every code
            bits = hamming(query, self.ucodes, mask)
            n, u = np.nonzero(bits <= radius)
            return n, u, bits[n, u], radius
        cand = query[:, None] ^ pats[None, :]
        pos = np.minimum(np.searchsorted(self.ucodes, cand), len(self.ucodes) - 1)
        n, k = np.nonzero(self.ucodes[pos] == cand)
        return n, pos[n, k], rad[k], radius

    def capped_bounds(self, query, mask, weights=None, near=None, radius=None):
        """Per clip (in bits, weighted), a lower bound of its DTW cost found through the inverted
        lists alone: every query segment n costs at least w_n * min(d_n, r + 1), d_n the smallest
        distance of n's code to a code of the clip, known exactly up to r (``radius``, at most
        that of ``near``, the :meth:`near_codes` triples). inf for empty clips."""
        n_q, n_c = len(query), self.n_clips
        n, u, r, R = near if near is not None else self.near_codes(query, mask, 1 if radius is None else radius)
        radius = R if radius is None else int(min(radius, R))
        clips, bounds = self.codes_clips()
        dist = np.full(n_q * n_c, radius + 1, dtype=np.uint8)
        for level in range(radius, -1, -1):  # smaller distances overwrite larger ones
            at = r == level
            lo, hi = bounds[u[at]], bounds[u[at] + 1]
            dist[np.repeat(n[at] * n_c, hi - lo) + clips[_ranges(lo, hi)]] = level
        lb = _weighted(dist.reshape(n_q, n_c), weights).sum(axis=0)
        lb[self.offsets[1:] == self.offsets[:-1]] = np.inf
        return lb

    def bigram_counts(self, query):
        """Per clip, how many adjacent query code pairs (q_n, q_n+1) occur as adjacent segments:
        a cheap, order-aware guess of the best clips (from the inverted lists)."""
        query = np.asarray(query, dtype=np.uint64)
        u = np.minimum(np.searchsorted(self.ucodes, query), max(len(self.ucodes) - 1, 0))
        present = self.ucodes[u] == query
        hits = []
        for n in range(len(query) - 1):
            if present[n] and present[n + 1]:
                la = self.order[self.ubounds[u[n]]:self.ubounds[u[n] + 1]]
                la = la[la + 1 < len(self.codes)] + 1
                hits.append(la[(self.uinverse[la] == u[n + 1]) & ~self.first[la]])
        if not hits:
            return np.zeros(self.n_clips, dtype=np.int64)
        return np.bincount(self.clip[np.concatenate(hits)], minlength=self.n_clips)

    def dtw_top(self, query, mask, top, weights=None, batch=None):
        """The ``top`` best clips by DTW score, exactly as the full computation ranks them (ties by
        clip number), evaluating only stretches of clips that can hold a path of cost <= K, K
        the running top-th cost:

        1. bounds from the inverted lists (:meth:`capped_bounds`) give every clip a lower bound;
           clips are taken in order of bound, then of the share of adjacent query code pairs
           they hold (:meth:`bigram_counts`); the first ``batch`` are evaluated whole, giving K;
        2. then clip chunks of growing size whose bound can still beat K: a segment whose every
           query row costs more than K cannot lie on a path of cost <= K, so such segments split
           the clips into islands; islands whose bound (each query row's cheapest segment in it,
           summed) exceeds K are dropped, DTW runs on the others with early abandoning (after
           each row, the island's cheapest accumulated cost plus the later rows' cheapest
           segments), and K tightens;
        3. the top clips are computed whole once more for their scores and locations.

        ``batch``: size of the first chunk (default ``top``). Counts of the work done are left
        in ``last_stats``. Returns (clip numbers best first, scores, first segments, last
        segments)."""
        query = np.asarray(query, dtype=np.uint64)
        none = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        if len(query) == 0 or len(self.codes) == 0 or top <= 0:
            return none
        n_q = len(query)
        care = max(int(popcount(np.array([np.uint64(mask)]))[0]), 1)
        exact = _integral(weights)  # integer costs compare exactly: ties can be broken by clip number
        nonempty = self.offsets[1:] > self.offsets[:-1]
        top = min(top, int(nonempty.sum()))
        if top == 0:
            return none
        table = _CodeTable(self, query, mask, weights)
        near = self.near_codes(query, mask)
        lb = self.capped_bounds(query, mask, weights, near, radius=1)
        density = self.bigram_counts(query) / np.maximum(np.diff(self.offsets), 1)
        order = np.lexsort((np.arange(self.n_clips), -density, lb))
        order = order[nonempty[order]]
        batch = max(batch or top, top)
        found_c, found_t = [], []
        K, K_clip, done = np.inf, None, 0
        self.last_stats = stats = {"chunks": 0, "clips": 0, "columns": 0, "dtw_columns": 0}
        while done < len(order):
            rest = order[done:]
            if np.isfinite(K):
                eps = 0.0 if exact else 1e-9 * max(1.0, K)
                if exact:
                    live = (lb[rest] < K) | ((lb[rest] == K) & (rest < K_clip))
                else:
                    live = lb[rest] <= K + eps
                rest = rest[live]
                if len(rest) == 0:
                    break
                order = np.concatenate([order[:done], rest])
            chunk = np.sort(order[done:done + batch])
            done += len(chunk)
            batch *= 2
            c, t = self._pruned(query, mask, weights, chunk, K, K_clip, table, stats)
            found_c.append(c)
            found_t.append(t)
            cc, tt = np.concatenate(found_c), np.concatenate(found_t)
            if len(cc) >= top:
                kth = np.lexsort((cc, tt))[top - 1]
                K, K_clip = tt[kth], (cc[kth] if exact else None)
        cc, tt = np.concatenate(found_c), np.concatenate(found_t)
        eps = 0.0 if exact else 1e-9 * max(1.0, K)
        pick = np.sort(cc[tt <= K + eps])
        cols = _ranges(self.offsets[pick], self.offsets[pick + 1])
        bits = table.bits(cols)
        cost = _weighted(bits, weights)  # the same products as the full computation's table
        final, start = _dtw_groups(lambda i: cost[i], n_q, self.first[cols], self._cmax(mask, weights))
        c, t, f, l = _best_per_clip(final, start, self.clip[cols], cols)
        best = np.lexsort((c, t))[:top]
        return c[best], t[best] / (n_q * care), f[best], l[best]

    def _pruned(self, query, mask, weights, clips, K, K_clip, table, stats):
        """Step 2 of :meth:`dtw_top` over the sorted clip numbers ``clips``: the clips whose cost
        is <= K (all when K is inf) with their exact costs (in bits, weighted); ``table`` a
        :class:`_CodeTable` of the query."""
        empty = (np.zeros(0, dtype=np.int64), np.zeros(0))
        exact = _integral(weights)
        w = None if weights is None else np.asarray(weights)[:, None].astype(np.int64 if exact else np.float64)
        finite = np.isfinite(K)
        eps = 0.0 if exact or not finite else 1e-9 * max(1.0, K)
        cols = _ranges(self.offsets[clips], self.offsets[clips + 1])
        stats["chunks"] += 1
        stats["clips"] += len(clips)
        stats["columns"] += len(cols)
        inv = self.uinverse[cols]
        if finite:  # walls: segments whose every query row costs more than K
            keep = table.colmin(inv) <= K + eps
            cols, inv = cols[keep], inv[keep]
            if len(cols) == 0:
                return empty
        bits = table.bits(cols, inv)
        first = np.r_[True, (cols[1:] != cols[:-1] + 1) | self.first[cols[1:]]]
        starts = np.flatnonzero(first)
        low = np.minimum.reduceat(bits, starts, axis=1)  # (N, islands) cheapest segment per row
        low = low.astype(np.int64) if w is None else low * w
        rest = np.zeros_like(low)
        rest[:-1] = np.cumsum(low[::-1], axis=0)[::-1][1:]
        clip = self.clip[cols[starts]]

        def can(bound, island):
            if not finite:
                return np.ones(len(bound), dtype=bool)
            if K_clip is None:
                return bound <= K + eps
            return (bound < K) | ((bound == K) & (clip[island] < K_clip))

        ok = can(rest[0] + low[0], np.arange(len(starts)))
        if not ok.any():
            return empty
        if not ok.all():
            keep = np.repeat(ok, np.diff(np.append(starts, len(cols))))
            cols, bits, first = cols[keep], bits[:, keep], first[keep]
            rest, clip = rest[:, ok], clip[ok]
        stats["dtw_columns"] += len(cols)
        at, final = _dtw_pruned(bits.astype(np.int64) if w is None else bits * w, first, rest, can)
        if len(at) == 0:
            return empty
        c = self.clip[cols[at]]
        new = np.r_[True, c[1:] != c[:-1]]
        best = np.minimum.reduceat(final, np.flatnonzero(new)).astype(np.float64)
        c = c[new]
        ok = best <= K + eps
        return c[ok], best[ok]
