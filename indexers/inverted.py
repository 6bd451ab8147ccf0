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

    def ubits(self, n):
        """(U, n) float bits of the distinct codes, computed once per n."""
        if getattr(self, "_ubits", None) is None or self._ubits.shape[1] != n:
            self._ubits = _bits(self.ucodes, n)
        return self._ubits

    # --- ranked ---------------------------------------------------------------------------------
    def local_costs(self, query, mask, weights=None):
        """(N, U) fraction of the mask's bits in which query segment n and distinct library code u
        differ, optionally times a per-query-segment weight."""
        mask = np.uint64(mask)
        care = max(int(popcount(np.array([mask]))[0]), 1)
        # mismatches on the mask: |q| + |u & mask| - 2 q.u over the bits, one matrix product
        top = int(self.ucodes.max()) if len(self.ucodes) else 0
        u = self.ubits(max(int(mask).bit_length(), top.bit_length(), 1))
        keep = _bits(np.array([mask]), u.shape[1])[0]
        q = _bits(query, u.shape[1]) * keep
        cost = q.sum(axis=1)[:, None] + (u @ keep)[None, :] - 2.0 * (q @ u.T)  # whole numbers
        if weights is not None:
            cost = cost * np.asarray(weights, dtype=np.float64)[:, None]
        return cost / care

    def dtw(self, query, mask, weights=None, clips=None):
        """Subsequence DTW (open begin and end, steps (1,0), (0,1), (1,1)) of the query's segment
        codes against every clip (or the clip numbers ``clips``) at once. Returns per clip of the
        index (cost / N, first segment, last segment); inf and -1 for clips without segments or
        not evaluated."""
        query = np.asarray(query, dtype=np.uint64)
        score = np.full(self.n_clips, np.inf)
        first_seg = np.full(self.n_clips, -1, dtype=np.int64)
        last_seg = np.full(self.n_clips, -1, dtype=np.int64)
        if len(self.codes) == 0 or len(query) == 0:
            return score, first_seg, last_seg
        care = max(int(popcount(np.array([np.uint64(mask)]))[0]), 1)
        cost = self.local_costs(query, mask, weights) * care  # in bits: exact sums when unweighted
        if clips is None:
            cols = None
        else:
            clips = np.unique(np.asarray(clips, dtype=np.int64))
            cols = _ranges(self.offsets[clips], self.offsets[clips + 1])
        final, start = self._dtw_columns(cost, cols)
        final /= len(query) * care
        cols = np.arange(len(self.codes)) if cols is None else cols
        if len(cols) == 0:
            return score, first_seg, last_seg
        clip = self.clip[cols]
        bounds = np.flatnonzero(np.r_[True, clip[1:] != clip[:-1]])
        best = np.minimum.reduceat(final, bounds)
        run = np.cumsum(np.r_[True, clip[1:] != clip[:-1]]) - 1
        at = np.flatnonzero(final <= best[run])
        _, firsts = np.unique(run[at], return_index=True)
        ends = at[firsts]
        score[clip[ends]] = final[ends]
        last_seg[clip[ends]] = cols[ends]
        first_seg[clip[ends]] = cols[start[ends]]
        return score, first_seg, last_seg

    def _dtw_columns(self, cost, cols=None):
        """Last row of the accumulated cost over library columns ``cols`` (all when None, else
        whole clips in order) and the column (position in cols) where each best path starts."""
        inv = self.uinverse if cols is None else self.uinverse[cols]
        first = self.first if cols is None else self.first[cols]
        clip = self.clip if cols is None else self.clip[cols]
        n_q, m = cost.shape[0], len(inv)
        idx = np.arange(m)
        longest = int(np.max(np.diff(self.offsets)))
        big = 4.0 * (n_q + longest + 1) * max(1.0, float(cost.max(initial=1.0)))  # > any in-clip spread
        offset = clip * big  # makes one running minimum restart at every clip
        prev = cost[0][inv]
        pstart = idx.copy()
        left = np.empty(m)
        lstart = np.zeros(m, dtype=np.int64)
        for i in range(1, n_q):
            d = cost[i][inv]
            # a_j = min(c[i-1, j-1], c[i-1, j]), no diagonal step into a clip's first segment
            left[1:] = prev[:-1]
            left[first] = np.inf
            lstart[1:] = pstart[:-1]
            use_left = left < prev
            a = np.where(use_left, left, prev)
            astart = np.where(use_left, lstart, pstart)
            # c[i, j] = S_j + min over k <= j in the clip of (a_k - S_(k-1)), S the running sum of d
            s = np.cumsum(d)
            v = a - s + d - offset
            run = np.minimum.accumulate(v)
            arg = np.maximum.accumulate(np.where(v <= run, idx, 0))
            prev = a[arg] + (s - s[arg] + d[arg])  # recomputed without the offsets
            pstart = astart[arg]
        return prev, pstart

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

    def dtw_top(self, query, mask, top, weights=None, batch=None):
        """The ``top`` best clips by DTW score, evaluating only clips whose lower bound can beat
        the top-th score found so far. Returns (clip numbers best first, scores, first, last)."""
        lb = self.lower_bounds(query, mask, weights)
        order = np.argsort(lb, kind="stable")
        order = order[np.isfinite(lb[order])]
        batch = batch or max(4 * top, 32)
        score = np.full(self.n_clips, np.inf)
        first = np.full(self.n_clips, -1, dtype=np.int64)
        last = np.full(self.n_clips, -1, dtype=np.int64)
        done = 0
        while done < len(order):
            chunk = order[done:done + batch]
            s, f, l = self.dtw(query, mask, weights, clips=chunk)
            score[chunk], first[chunk], last[chunk] = s[chunk], f[chunk], l[chunk]
            done += len(chunk)
            kth = np.sort(score)[min(top, self.n_clips) - 1]
            rest = order[done:]
            if len(rest) == 0 or lb[rest[0]] > kth:
                break
            batch = int(np.searchsorted(lb[rest], kth, side="right"))  # every clip that may still beat it
        best = np.argsort(score, kind="stable")[:top]
        best = best[np.isfinite(score[best])]
        return best, score[best], first[best], last[best]
