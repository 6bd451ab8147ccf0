"""Two-way scores: a clip matches a query when the query is found in the clip *and* the clip's own
action is found in the query.

The forward search (the query's best occurrence in a clip) alone ranks a long clip that contains
a few steps of walking beside clips that are all walking, and a clip of the query's subject doing
something else after the same standing start beside clips of the action. The reverse direction
searches each candidate clip's most active part (``max_query_seconds``, else its whole length) in
the query: a clip whose action is not in the query gets a high reverse cost.

The two costs are on different scales for every query and every clip (a query or a clip that
moves much costs more against anything), so each is standardised against one shared reference set
before they are mixed: ``REFERENCE_CLIPS`` library clips chosen by a hash of their ids (so the set
does not depend on the order of the library) and cut to their middle ``REFERENCE_SECONDS``:

    score = (1 - r) * (forward - mu_q) / sd_q + r * (reverse - mu_c) / sd_c

with mu_q, sd_q the query's forward costs over the reference pieces and mu_c, sd_c the clip's
reverse (its active part) costs over the same pieces, computed the first time a search meets the
clip and kept in the library's prepared state (``r`` is the ``two_way`` parameter; 0 is the
one-way search).
The score is lower-is-better, in standard deviations; matched frames stay the forward match's.

Hub correction (``hub`` = a > 0): some clips are easy to match for any query: a long clip holding
many actions, or a subject's clip that the same subject's other clips match closely. Each
clip's *hubness* h_c is the mean of its ``HUB_NEIGHBOURS`` best two-way scores against
``HUB_SEEDS`` library pieces (the middle ``HUB_SECONDS`` of clips chosen by the same hash, each
searched as a query would be), and a query's score becomes ``score - a * h_c``: a clip that
everything matches well gets its score raised by a times how well (h_c is negative), a clip only
its own action matches keeps its score. It uses no labels, only the library, so it is the
same on any library (in the spirit of CSLS, Conneau et al. 2018, and of hubness reduction in
nearest-neighbour retrieval).
"""

import hashlib
import json
from collections import OrderedDict

import numpy as np

from ..code_version import code_version
from ._kernels import _row, most_active_window, motion_weights
from .pose_sets import pose_rows, set_cost

REFERENCE_CLIPS = 16
REFERENCE_SECONDS = 8.0
MIN_SPREAD = 1e-6
HUB_SEEDS = 32        # library pieces a clip's hubness is measured against
HUB_SECONDS = 4.0     # each the middle of a clip, as fusion's feedback seeds
HUB_NEIGHBOURS = 5    # h_c: the mean of a clip's best this many scores among the pieces
STATE_VERSION = 1     # of what :meth:`TwoWayState.fingerprint` covers; raise it when the values change
VALUE_FREE = ("poses",)   # parameters no stored value depends on (the pose-set score is per search)
# bytes of candidate clips' active parts (cost sides and row weights) one state keeps between
# searches, the least recently used dropped beyond: dtw_3d's defaults take 600 bytes a row (18
# joints; at most 240 rows, 8 s: 144 kB a clip), up to 600 MB for a library of a million rows
ACTIVE_BYTES = 160 * 2 ** 20


def slice_features(features, rows):
    """A feature dict cut to ``rows`` (``joint_names`` kept)."""
    return {k: (v if k == "joint_names" else v[rows]) for k, v in features.items()}


def active_rows(tech, features, idx, w, fps):
    """Rows of a clip's most active window (``max_query_seconds``, the whole clip when 0 or
    shorter): the part of the clip that is searched in the query."""
    n = len(tech.feature_points(features, idx))
    seconds = float(tech.params.get("max_query_seconds") or 0.0)
    m = max(1, int(round(seconds * fps)))   # as active_part: at least one frame
    if seconds <= 0 or n <= m:
        return np.arange(n)
    a = most_active_window(tech.feature_points(features, idx), m)
    return np.arange(a, a + m)


def middle_rows(n, fps, seconds=REFERENCE_SECONDS):
    m = min(n, max(1, int(round(seconds * fps))))
    a = (n - m) // 2
    return np.arange(a, a + m)


def reference_order(clips):
    """Indices of ``clips`` ordered by a hash of the clip id (order-free, stable across runs)."""
    return sorted(range(len(clips)), key=lambda k: hashlib.sha1(clips[k].encode()).hexdigest())


PAD = 1e30   # local cost of the padding cells of a batch (finite: no inf - inf in the row method)


def best_costs(matrices, dtype=np.float32):
    """Subsequence DTW cost divided by the row count of every local cost matrix in ``matrices``
    (the search's normalised score), computed in one row loop over the padded batch, in float32
    by default (a standardised score needs no more: the error is below 1e-5 of a cost).

    Padding columns come after a matrix's own columns, so the row method's running minimum never
    reaches back into them; padding rows come after its last row, where its cost is read."""
    if not matrices:
        return np.zeros(0)
    rows = np.array([c.shape[0] for c in matrices])
    cols = np.array([c.shape[1] for c in matrices])
    k, n, m = len(matrices), int(rows.max()), int(cols.max())
    C = np.full((k, n, m), PAD, dtype)
    for b, c in enumerate(matrices):
        C[b, : c.shape[0], : c.shape[1]] = c
    valid = np.arange(m)[None, :] < cols[:, None]
    out = np.empty(k)
    D = C[:, 0].copy()
    for i in range(n):
        if i:
            D = _row(D, C[:, i])
        done = rows == i + 1
        if done.any():
            out[done] = np.where(valid[done], D[done], np.inf).min(axis=1)
    return out.astype(np.float64) / rows


def _concat(pieces):
    keys = [k for k in pieces[0] if k != "joint_names"]
    out = {k: np.concatenate([p[k] for p in pieces]) for k in keys}
    out["joint_names"] = pieces[0]["joint_names"]
    return out


def _weighted(C, rw):
    return C if rw is None else C * rw[:, None]


def row_weights_of(tech, features, idx, w, fps):
    if tech.params.get("weighting", "none") == "none":
        return None
    n = len(tech.feature_points(features, idx))
    return motion_weights(lambda a, b: tech.feature_frame_costs(features, idx, w, a, b), n, fps)


def _spread(costs):
    c = np.asarray(costs, np.float64)
    if len(c) == 0:
        return 0.0, 1.0
    return float(c.mean()), max(float(c.std()), MIN_SPREAD, 1e-3 * abs(float(c.mean())))


CHUNK_CELLS = 4_000_000   # local costs per batch of best_costs (32 MB of float64)


def _batched(matrices_of, keys):
    """best_costs over the matrices ``matrices_of(k)`` for every k of ``keys``, batched by size:
    one array of costs per key."""
    out, batch, cells = [], [], 0
    keys = list(keys)
    for i, k in enumerate(keys):
        mats = matrices_of(k)
        batch.append(len(mats))
        out.extend(mats)
        cells += sum(m.size for m in mats)
        if cells >= CHUNK_CELLS or i == len(keys) - 1:
            costs = best_costs(out)
            yield from np.split(costs, np.cumsum(batch)[:-1])
            out, batch, cells = [], [], 0


class TwoWayState:
    """A library's reference pieces, and each clip's reverse statistics (``mu``, ``sd``: its active
    part's costs over the pieces), computed the first time the clip is a candidate and kept: a
    search re-ranks a short list, so a session pays for the clips it meets, not for the library.
    The candidates' active parts (cost side and row weights) are kept too, up to ACTIVE_BYTES
    (least recently used dropped first): the next search that meets the clip reuses them."""

    def __init__(self, tech, entries, idx, w, fps):
        self.entries, self.idx, self.w, self.fps = entries, idx, w, fps
        self.ranked = reference_order([e.clip for e in entries])  # reference and hub clips come first
        self.order = self.ranked[:REFERENCE_CLIPS]
        pieces = [self._middle(tech, k, REFERENCE_SECONDS) for k in self.order]
        self.sizes = [len(tech.feature_points(p, idx)) for p in pieces]
        self.reference = tech.cost_side(_concat(pieces), idx, w)
        self.mu = np.full(len(entries), np.nan)
        self.sd = np.full(len(entries), np.nan)
        self.hub = np.full(len(entries), np.nan)
        self._seeds = None
        self._pose_refs = None
        self._active = OrderedDict()   # (clip index, _active_key) -> (side, row weights, bytes)
        self._active_bytes = 0
        self.dirty = False  # values computed since they were last stored (library/search_state.py)

    def _middle(self, tech, k, seconds):
        """Clip ``k``'s features cut to their middle ``seconds``."""
        f = self.entries[k].features
        return slice_features(f, middle_rows(len(tech.feature_points(f, self.idx)), self.fps, seconds))

    def _active_key(self, tech):
        """What an active part depends on besides its clip: the technique and its parameters, the
        joints, their weights and the frame rate."""
        return (tech.name, repr(sorted(tech.params.items())), np.asarray(self.idx).tobytes(),
                np.asarray(self.w, np.float64).tobytes(), float(self.fps))

    def active(self, tech, k, key=None):
        """(operands, motion weights) of clip ``k``'s active part, kept (read-only) for the next
        search that meets the clip; ``key``: :meth:`_active_key` when the caller has it."""
        key = (int(k), key or self._active_key(tech))
        hit = self._active.get(key)
        if hit is not None:
            try:
                self._active.move_to_end(key)
            except KeyError:   # dropped meanwhile by a search in another thread
                pass
            return hit[0], hit[1]
        e = self.entries[k]
        part = slice_features(e.features, active_rows(tech, e.features, self.idx, self.w, self.fps))
        side, rw = tech.cost_side(part, self.idx, self.w), row_weights_of(tech, part, self.idx, self.w, self.fps)
        arrays = [a for a in (*side, rw) if isinstance(a, np.ndarray) and a is not self.w]
        for a in arrays:
            a.setflags(write=False)
        size = sum(a.nbytes for a in arrays)
        if size <= ACTIVE_BYTES:
            self._active[key] = (side, rw, size)
            self._active_bytes += size
            while self._active_bytes > ACTIVE_BYTES and self._active:
                self._active_bytes -= self._active.popitem(last=False)[1][2]
        return side, rw

    def statistics(self, tech, ks, parts=None):
        """Fill ``mu`` and ``sd`` of clips ``ks`` that have none yet (``parts``: their active parts
        when the caller has them)."""
        parts = parts or {}
        todo = [k for k in dict.fromkeys(int(k) for k in ks) if np.isnan(self.mu[k])]
        order = np.array(self.order)
        for k, costs in zip(todo, _batched(lambda k: self._in_pieces(tech, *(parts.get(k) or self.active(tech, k))),
                                           todo)):
            self.mu[k], self.sd[k] = _spread(costs[order != k])
            self.dirty = True

    def _in_pieces(self, tech, side, rw):
        C = _weighted(tech.side_cost(side, self.reference), rw)
        edges = np.cumsum([0] + self.sizes)
        return [C[:, a:b] for a, b in zip(edges[:-1], edges[1:])]

    def seeds(self, tech):
        """The hub pieces, computed once: the middle HUB_SECONDS of the first HUB_SEEDS clips in
        hash order as one side (``side``, row weights ``rw``, ``edges`` between pieces), each
        piece's clip index (``clips``) and its forward statistics over the reference pieces as a
        query's (``mu``, ``sd``)."""
        if self._seeds is None:
            ks = self.ranked[:HUB_SEEDS]
            parts = [self._middle(tech, k, HUB_SECONDS) for k in ks]
            sides = [tech.cost_side(p, self.idx, self.w) for p in parts]
            rws = [row_weights_of(tech, p, self.idx, self.w, self.fps) for p in parts]
            sizes = [len(tech.feature_points(p, self.idx)) for p in parts]
            stats = [self.query_spread(tech, sd, rw, self.entries[k].clip) for k, sd, rw in zip(ks, sides, rws)]
            rw = None if rws[0] is None else np.concatenate(rws)
            self._seeds = {"clips": np.array(ks, int), "side": tech.cost_side(_concat(parts), self.idx, self.w),
                           "rw": rw, "edges": np.cumsum([0] + sizes), "sizes": np.array(sizes, float),
                           "mu": np.array([m for m, _ in stats]), "sd": np.array([d for _, d in stats])}
        return self._seeds

    def hubness(self, tech, ks, r, seconds):
        """Fill ``hub`` of clips ``ks`` that have none yet: the mean of the clip's HUB_NEIGHBOURS
        lowest two-way scores with every hub piece of another clip as the query (the reverse
        weight ``r`` shortened for the pieces' length as for a short query, ``seconds`` being
        ``max_query_seconds``); 0 when no other clip gives a piece."""
        todo = [k for k in dict.fromkeys(int(k) for k in ks) if np.isnan(self.hub[k])]
        if not todo:
            return
        key = self._active_key(tech)
        parts = {k: self.active(tech, k, key) for k in todo}   # cut once, for the statistics and below
        self.statistics(tech, todo, parts)
        sd = self.seeds(tech)
        edges, n = sd["edges"], sd["sizes"]
        rs = r * np.minimum(1.0, n / (seconds * self.fps)) if seconds > 0 else np.full(len(n), r)
        for k in todo:
            keep = sd["clips"] != k
            if not keep.any():
                self.hub[k] = 0.0
                continue
            # clip k's active part searched in every piece
            side, rw = parts[k]
            R = _weighted(tech.side_cost(side, sd["side"]), rw)
            back = best_costs([R[:, a:b] for a, b in zip(edges[:-1], edges[1:])])
            rev = rs * (back - self.mu[k]) / self.sd[k]
            # every piece searched in clip k (one product for all pieces), the row loop only for
            # pieces whose lower bound (the mean of their rows' minima) can still be among the
            # best HUB_NEIGHBOURS scores: the hubness is exact
            C = _weighted(tech.side_cost(sd["side"], tech.cost_side(self.entries[k].features, self.idx, self.w)),
                          sd["rw"])
            low = np.add.reduceat(C.min(axis=1), edges[:-1]) / n
            bound = np.where(keep, (1 - rs) * (low - sd["mu"]) / sd["sd"] + rev, np.inf)
            order = np.argsort(bound)[: int(keep.sum())]
            scores = np.full(len(n), np.inf)
            for i in range(0, len(order), HUB_NEIGHBOURS + 3):
                part = order[i:i + HUB_NEIGHBOURS + 3]
                fwd = best_costs([C[edges[j]:edges[j + 1]] for j in part])
                scores[part] = (1 - rs[part]) * (fwd - sd["mu"][part]) / sd["sd"][part] + rev[part]
                done = np.sort(scores)[:HUB_NEIGHBOURS]
                rest = order[i + len(part):]
                if len(done) == HUB_NEIGHBOURS and np.isfinite(done[-1]) and (not len(rest) or done[-1] <= bound[rest[0]]):
                    break
            self.hub[k] = float(np.sort(scores[keep])[:HUB_NEIGHBOURS].mean())
            self.dirty = True

    def pose_side(self, tech, features):
        """A feature dict's frames taken POSE_FPS times a second, as one side (pose_sets.py)."""
        n = len(tech.feature_points(features, self.idx))
        return tech.cost_side(slice_features(features, pose_rows(n, self.fps)), self.idx, self.w)

    def poses(self, tech, ks, q_features, own_clip=None):
        """Pose-set scores of clips ``ks`` for a query of features ``q_features``: the costs
        standardised by the query's costs over the whole reference clips (its own clip left out)."""
        if self._pose_refs is None:
            self._pose_refs = [self.pose_side(tech, self.entries[k].features) for k in self.order]
        q = self.pose_side(tech, q_features)
        ref = np.array([set_cost(tech, q, s) for s in self._pose_refs])
        mu, sd = _spread(ref[self._not_own(own_clip)])
        costs = np.array([set_cost(tech, q, self.pose_side(tech, self.entries[int(k)].features)) for k in ks])
        return (costs - mu) / sd

    # keeping the values between sessions (the library index stores them beside its cache) ------
    def fingerprint(self, tech):
        """A digest of what the values depend on: the technique and its parameters (all but
        VALUE_FREE), the joints, and the ids and content digests of the reference and hub clips;
        None when one of those has no content digest (entries not from a cache: nothing to key
        them by)."""
        ks = self.ranked[:max(REFERENCE_CLIPS, HUB_SEEDS)]
        if any(not getattr(self.entries[k], "content", "") for k in ks):
            return None
        text = json.dumps({"version": STATE_VERSION, "code": code_version(), "technique": tech.name,
                           "params": {k: repr(v) for k, v in sorted(tech.params.items()) if k not in VALUE_FREE},
                           "joints": [str(n) for n in (getattr(self.idx, "names", None) or list(self.idx))],
                           "weights": [float(x) for x in np.ravel(self.w)], "fps": float(self.fps),
                           "clips": [(self.entries[k].clip, self.entries[k].content) for k in ks],
                           "constants": [REFERENCE_CLIPS, REFERENCE_SECONDS, HUB_SEEDS, HUB_SECONDS, HUB_NEIGHBOURS]},
                          sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:24]

    def export(self):
        """The known values as plain arrays (clip ids, content digests, mu, sd, hub), for storing."""
        keep = np.flatnonzero(np.isfinite(self.mu) | np.isfinite(self.hub))
        return {"clips": np.array([self.entries[k].clip for k in keep], dtype=str),
                "content": np.array([getattr(self.entries[k], "content", "") for k in keep], dtype=str),
                "mu": self.mu[keep].astype(np.float64), "sd": self.sd[keep].astype(np.float64),
                "hub": self.hub[keep].astype(np.float64)}

    def absorb(self, arrays):
        """Take stored values of the clips whose id and content digest match an entry (a clip
        changed since is computed again); raises ValueError on arrays of the wrong shape or kind."""
        clips, content = np.asarray(arrays["clips"]), np.asarray(arrays["content"])
        mu, sd, hub = (np.asarray(arrays[k]) for k in ("mu", "sd", "hub"))
        n = len(clips)
        if not (clips.ndim == content.ndim == mu.ndim == sd.ndim == hub.ndim == 1
                and len(content) == len(mu) == len(sd) == len(hub) == n
                and clips.dtype.kind == content.dtype.kind == "U"
                and all(a.dtype.kind == "f" for a in (mu, sd, hub))):
            raise ValueError("stored two-way values of the wrong shape or kind")
        at = {(e.clip, getattr(e, "content", "")): k for k, e in enumerate(self.entries)}
        for i, key in enumerate(zip(clips.tolist(), content.tolist())):
            k = at.get(key)
            if k is None or not key[1]:
                continue
            if np.isnan(self.mu[k]) and np.isfinite(mu[i]) and np.isfinite(sd[i]) and sd[i] > 0:
                self.mu[k], self.sd[k] = float(mu[i]), float(sd[i])
            if np.isnan(self.hub[k]) and np.isfinite(hub[i]) and np.isfinite(self.mu[k]):
                self.hub[k] = float(hub[i])

    def _not_own(self, own_clip):
        """Mask of the reference clips that are not the query's own clip (left out of its spread)."""
        return np.array([self.entries[k].clip != own_clip for k in self.order], bool)

    def query_spread(self, tech, q_side, rw, own_clip=None):
        """(mu_q, sd_q): the query's forward costs over the reference pieces (its own clip's piece
        left out)."""
        costs = best_costs(self._in_pieces(tech, q_side, rw))
        return _spread(costs[self._not_own(own_clip)])

    def reverse(self, tech, ks, q_side):
        """Clips ``ks``' active parts searched in the query, standardised by each clip's statistics."""
        ks = np.array(list(ks), int)
        if not len(ks):
            return np.zeros(0)
        key = self._active_key(tech)
        parts = {int(k): self.active(tech, k, key) for k in dict.fromkeys(ks.tolist())}
        self.statistics(tech, ks, parts)
        mats = [_weighted(tech.side_cost(parts[int(k)][0], q_side), parts[int(k)][1]) for k in ks]
        return (best_costs(mats) - self.mu[ks]) / self.sd[ks]
