"""F-segments, inverted lists and the three ways to match a query's feature sequence.

A clip's frames carry one feature code each (uint64, bit i = feature i). Its F-segments are the
maximal runs of equal codes; the clip becomes the sequence of its segment codes. A library is
the concatenation of its clips' segment sequences (``SegmentIndex``), with the clip of every
segment kept aside so that no match crosses from one clip into the next.

* Exact hits (the thesis's eq. 3.1): positions k where the query's segment codes v_0..v_N occur
  consecutively, H = intersection over n of (L(v_n) - n), computed iteratively as
  L^0 = L(v_0) + 1, L^(n+1) = (L^n & L(v_(n+1))) + 1, H = L^N - (N + 1).
* Fuzzy hits: each query element is a (value, mask) pair, a library segment matches it when they
  agree on the mask's bits. Consecutive library segments that match the same element form one
  group (Müller's adaptive fuzzy hits); consecutive query elements must be disjoint (admissible).
* Ranked: subsequence DTW of the query's segment sequence against the library's, local cost the
  fraction of cared bits that differ; score = accumulated cost / number of query segments (0 is
  a perfect match, lower is better), one best location per clip.
"""

import numpy as np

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


def _bits(codes, n):
    """(len, n) float 0/1 matrix of the low n bits of uint64 codes."""
    shifts = np.arange(n, dtype=np.uint64)
    return ((np.asarray(codes, dtype=np.uint64)[:, None] >> shifts) & np.uint64(1)).astype(np.float64)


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


def _weighted(bits, weights):
    """Float costs: bits, times a per-row weight when given (the same products on every path)."""
    cost = bits.astype(np.float64)
    if weights is not None:
        cost *= np.asarray(weights, dtype=np.float64)[:, None]
    return cost


_BALLS = {}


def hamming_ball(mask, limit=2500):
    """XOR patterns of up to R of the mask's bits and their weights, R the largest radius whose
    ball holds at most ``limit`` codes (at least 1). Cached per mask."""
    mask = int(mask)
    if (mask, limit) not in _BALLS:
        from itertools import combinations
        from math import comb
        bits = [1 << b for b in range(64) if (mask >> b) & 1]
        radius, size = 0, 1
        while radius < len(bits) and (size + comb(len(bits), radius + 1) <= limit or radius == 0):
            radius += 1
            size += comb(len(bits), radius)
        pats, rad = [0], [0]
        for r in range(1, radius + 1):
            for c in combinations(bits, r):
                pats.append(sum(c))
                rad.append(r)
        _BALLS[mask, limit] = (np.array(pats, dtype=np.uint64), np.array(rad, dtype=np.uint8), radius)
    return _BALLS[mask, limit]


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


def _dtw_abandoning(cost, first, cmax, rest, can):
    """:func:`_dtw_groups` on a (N, m) cost matrix with early abandoning: after each row i an
    island (group) g is dropped unless ``can(b, g)`` for b its cheapest accumulated cost plus
    ``rest[i, g]`` (a lower bound of the later rows' costs). The surviving islands' results are
    those of the full computation. Returns (surviving column positions, final costs, start
    positions)."""
    n_q, m = cost.shape
    pos = np.arange(m)
    island = np.cumsum(first) - 1
    starts = np.flatnonzero(first)
    longest = int(np.diff(np.append(starts, m)).max())
    big = 4.0 * (n_q + longest + 1) * max(1.0, float(cmax))
    prev = cost[0].copy()
    pstart = pos.copy()
    fst = first.copy()
    for i in range(n_q):
        if i:
            d = cost[i][pos] if len(pos) < m else cost[i]
            idx = np.arange(len(pos))
            left = np.empty(len(pos))
            left[1:] = prev[:-1]
            left[fst] = np.inf
            lstart = np.empty(len(pos), dtype=np.int64)
            lstart[1:] = pstart[:-1]
            use_left = left < prev
            a = np.where(use_left, left, prev)
            astart = np.where(use_left, lstart, pstart)
            s = np.cumsum(d)
            v = a - s + d - (np.cumsum(fst) - 1) * big
            run = np.minimum.accumulate(v)
            arg = np.maximum.accumulate(np.where(v <= run, idx, 0))
            prev = a[arg] + (s - s[arg] + d[arg])
            pstart = astart[arg]
        if i < n_q - 1:
            at = np.flatnonzero(fst)
            g = island[pos[at]]
            ok = can(np.minimum.reduceat(prev, at) + rest[i, g], g)
            if not ok.all():
                if not ok.any():
                    return pos[:0], prev[:0], pstart[:0]
                keep = np.repeat(ok, np.diff(np.append(at, len(pos))))
                pos, prev, pstart, fst = pos[keep], prev[keep], pstart[keep], fst[keep]
    return pos, prev, pstart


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


class SegmentIndex:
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
            self._masked[mask] = SegmentIndex(np.split(codes[pos], splits), np.split(self.rows[pos], splits), frames)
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
                raise ValueError(f"fuzzy query not admissible: elements {n} and {n + 1} can match "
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

    def near_codes(self, query, mask):
        """Library codes within Hamming distance R of each query code on the mask's bits (R from
        :func:`hamming_ball`): (query row, distinct code id, distance) triples, and R."""
        query = np.asarray(query, dtype=np.uint64)
        pats, rad, radius = hamming_ball(mask)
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
        the R of :meth:`near_codes`). inf for empty clips."""
        n_q, n_c = len(query), self.n_clips
        n, u, r, R = near if near is not None else self.near_codes(query, mask)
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
        hits = []
        for a, b in zip(query[:-1], query[1:]):
            la, lb = self.inverted_list(a), self.inverted_list(b)
            if len(la) and len(lb):
                nxt = np.sort(la) + 1
                i = np.minimum(np.searchsorted(lb, nxt), len(lb) - 1)
                hits.append(nxt[lb[i] == nxt])
        if not hits:
            return np.zeros(self.n_clips, dtype=np.int64)
        pos = np.concatenate(hits)
        pos = pos[~self.first[pos]]
        return np.bincount(self.clip[pos], minlength=self.n_clips)

    def _bits_of(self, query, mask, cols, table=None):
        """(N, len(cols)) uint8 distances of the query codes to the codes of segments ``cols``,
        through a per-distinct-code table when that is smaller."""
        if table is not None:
            return table[:, self.uinverse[cols]]
        return hamming(query, self.codes[cols], mask)

    def dtw_top(self, query, mask, top, weights=None, batch=None):
        """The ``top`` best clips by DTW score, exactly as the full computation ranks them (ties by
        clip number), evaluating only stretches of clips that can hold a path of cost <= K:

        1. a guess: the ``batch`` clips sharing most adjacent code pairs with the query (then
           the lowest bounds) are evaluated whole; their top-th cost is an upper bound K of the
           answer's top-th (and its clip, K_clip, breaks ties);
        2. bounds from the inverted lists (:meth:`capped_bounds`) keep the clips that may cost
           <= K; in them a segment whose every query row costs more than K cannot lie on such a
           path, so it splits the clips into islands; islands whose bound (each query row's
           cheapest segment in it, summed) exceeds K are dropped;
        3. DTW on the remaining islands with early abandoning (after each query row, the
           island's cheapest accumulated cost plus the later rows' cheapest segments);
           a clip whose best island finishes <= K has exactly that cost.

        Returns (clip numbers best first, scores, first segments, last segments)."""
        query = np.asarray(query, dtype=np.uint64)
        none = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        if len(query) == 0 or len(self.codes) == 0 or top <= 0:
            return none
        n_q = len(query)
        care = max(int(popcount(np.array([np.uint64(mask)]))[0]), 1)
        cmax = self._cmax(mask, weights)
        w = np.ones(n_q) if weights is None else np.asarray(weights, dtype=np.float64)
        exact = weights is None  # integer costs compare exactly: ties can be broken by clip number
        nonempty = np.flatnonzero(self.offsets[1:] > self.offsets[:-1])
        if len(nonempty) == 0:
            return none
        top = min(top, len(nonempty))
        table = hamming(query, self.ucodes, mask) if len(self.ucodes) <= 4 * len(self.codes) // max(n_q, 1) else None
        # 1. the guess
        batch = max(batch or top, top)
        grams = self.bigram_counts(query)
        pick = nonempty[np.lexsort((nonempty, -grams[nonempty]))[:batch]]
        pick = np.sort(pick)
        cols = _ranges(self.offsets[pick], self.offsets[pick + 1])
        bits = self._bits_of(query, mask, cols, table)
        cost = _weighted(bits, weights)
        first = self.first[cols].copy()
        final, start = _dtw_groups(lambda i: cost[i], n_q, first, cmax)
        c0, t0, f0, l0 = _best_per_clip(final, start, self.clip[cols], cols)
        kth = np.lexsort((c0, t0))[top - 1]
        K, K_clip = t0[kth], (c0[kth] if exact else None)
        eps = 0.0 if exact else 1e-9 * max(1.0, K)
        self.last_stats = {"K": K}
        # 2. bounds, then islands
        near = self.near_codes(query, mask)
        radius = int(np.floor((K + eps) / float(np.min(w))))
        lb = self.capped_bounds(query, mask, weights, near, radius)
        if exact:
            ok = (lb < K) | ((lb == K) & (np.arange(self.n_clips) < K_clip))
        else:
            ok = lb <= K + eps
        ok[pick] = False
        cand = np.flatnonzero(ok)
        c, t, f, l = self._islands(query, mask, w, weights, cand, K, eps, near, cmax, K_clip, table)
        found = t <= K + eps
        c, t, f, l = (np.concatenate([a, b[found]]) for a, b in zip((c0, t0, f0, l0), (c, t, f, l)))
        best = np.lexsort((c, t))[:top]
        return c[best], t[best] / (n_q * care), f[best], l[best]

    def _islands(self, query, mask, w, weights, cand, K, eps, near, cmax, K_clip, table):
        """Steps 2 and 3 of :meth:`dtw_top` over the clips ``cand``: per clip with a finished
        island (clip, best island cost, first segment, last segment)."""
        n_q = len(query)
        n, u, r, radius = near
        empty = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        stats = self.last_stats
        stats["clips"] = len(cand)
        cols = _ranges(self.offsets[cand], self.offsets[cand + 1])
        stats["columns"] = len(cols)
        if radius + 1 <= K + eps:  # walls only where the inverted lists tell the distances
            bits = self._bits_of(query, mask, cols, table)
        else:
            colmin_u = np.full(len(self.ucodes), float(np.min(w)) * (radius + 1))
            np.minimum.at(colmin_u, u, w[n] * r)
            cols = cols[colmin_u[self.uinverse[cols]] <= K + eps]
            bits = self._bits_of(query, mask, cols, table)
        stats["near"] = len(cols)
        if len(cols) == 0:
            return empty
        cost = _weighted(bits, weights)
        keep = cost.min(axis=0) <= K + eps
        cols, cost, bits = cols[keep], cost[:, keep], bits[:, keep]
        if len(cols) == 0:
            return empty
        first = np.r_[True, (cols[1:] != cols[:-1] + 1) | self.first[cols[1:]]]
        starts = np.flatnonzero(first)
        low = _weighted(np.minimum.reduceat(bits, starts, axis=1), weights)  # (N, islands) cheapest per row
        rest = np.zeros_like(low)
        rest[:-1] = np.cumsum(low[::-1], axis=0)[::-1][1:]
        clip = self.clip[cols[starts]]

        def can(bound, clip):
            if K_clip is None:
                return bound <= K + eps
            return (bound < K) | ((bound == K) & (clip < K_clip))

        ok = can(rest[0] + low[0], clip)
        stats.update(kept=len(cols), islands=len(starts), good_islands=int(ok.sum()))
        if not ok.any():
            return empty
        keep = np.repeat(ok, np.diff(np.append(starts, len(cols))))
        cols, cost, first, rest, clip = cols[keep], cost[:, keep], first[keep], rest[:, ok], clip[ok]
        stats["dtw_columns"] = len(cols)
        at, final, start = _dtw_abandoning(cost, first, cmax, rest, lambda b, g: can(b, clip[g]))
        stats["finished_columns"] = len(at)
        if len(at) == 0:
            return empty
        return _best_per_clip(final, start, self.clip[cols[at]], cols[at], cols)
