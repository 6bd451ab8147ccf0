"""The search shared by the two DTW techniques (``DTWTechnique``), over the kernels of ``_kernels``."""

import math
from dataclasses import replace

import numpy as np

from .. import params as checks
from ..base import Match, Query, Technique, entries_of
from ..entries import frame_range
from ._kernels import (WEIGHTINGS, Blocks, _row_weighted, accumulate, backtrack, backtrack_banded, bound_query,
                       clip_lower_bounds, dtw, most_active_window, motion_weights, projection_basis,
                       subsequence_search, whole_row)
from ...io_amc.errors import ParameterError
from ..motion_data import INDEX_FPS
from .per_search import one_search
from .two_way import TwoWayState


WARM_BATCH = 8  # clips between two progress reports (and cancel checks) of warm


def weight_param(technique, key, value, zero_means, high=2.0):
    """``value`` as a float from 0 (``zero_means``) to ``high``, else a ParameterError naming
    ``technique`` and ``key`` (booleans are refused, though Python counts them as numbers)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0.0 <= float(value) <= high:
        raise ParameterError(f"{technique}: {key} must be a number from 0 ({zero_means}) to {high:g}, "
                             f"not {value!r}")
    return float(value)


class Selection(np.ndarray):
    """Indices of the selected joints in the library's joint list, with their names (``names``),
    so that a query's own columns are found by name (:meth:`DTWTechnique.query_indices`)."""

    def __array_finalize__(self, obj):
        self.names = getattr(obj, "names", None)


class DTWTechnique(Technique):
    """Shared search of the two DTW techniques.

    Subsequence mode (default) ranks clips by the cost of the query's best occurrence divided by
    the query's frame count; with ``top`` set it runs the fast path: the library packed into
    :class:`Blocks` (once per entries list), clips skipped by projection lower bounds, float32
    local costs as matrix products, the row DP, then exact float64 rescoring of the few clips
    that can be in the top. ``top=None``, a band, or whole mode use the plain float64 path.

    With ``weighting="motion"`` (subsequence mode) each query frame's local costs are multiplied
    by its motion weight (:func:`motion_weights`, mean 1), so a query that is mostly still is
    matched on its movement; the bounds and the float32 slack are weighted the same way, so the
    fast path stays exact.

    Subclasses give: ``default_joints``, ``joint_weights(names)``, ``features(data)``,
    ``frame_costs(qdata, idx, w, a, b)`` (local costs between the query's own frames),
    ``library_operands(features, idx, w)`` (per-frame float32 operands), ``query_variants(...)``
    (local cost closures, one per mirror variant, with ``.ops``), ``plain_cost(...)`` (float64
    reference), ``cell_error`` (float32 error bound of one local cost), ``bound_rank``,
    ``bound_rows``, ``bound_features`` and ``bound_to_cost`` (the projection lower bound)."""

    localises = True
    threshold = 1.0          # global match threshold on the normalised cost (set by subclasses)
    # band: frames either side of the diagonal; subsequence mode keeps 2 band + 1 layers of the
    # accumulated costs, so a wide band is refused by its memory (_kernels.MAX_BAND_CELLS)
    kinds = {"band": checks.OPTIONAL_INT}
    limits = {"band": (0, math.inf), "max_query_seconds": (0, 3600), "two_way": (0, 1)}
    whole_coefficients = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    whole_threshold = 50.0

    def __init__(self, **params):
        super().__init__(**params)
        if self.params["mode"] not in ("subsequence", "whole"):
            raise ParameterError(f"{self.name}: mode must be 'subsequence' or 'whole', not {self.params['mode']!r}")
        if not 0.0 <= float(self.params.get("two_way") or 0.0) <= 1.0:
            raise ParameterError(f"{self.name}: two_way must be between 0 (one-way) and 1, "
                                 f"not {self.params.get('two_way')!r}")
        weight_param(self.name, "hub", self.params.get("hub") or 0.0, "no hub correction")
        weight_param(self.name, "poses", self.params.get("poses") or 0.0, "no pose-set score", high=4.0)
        if not float(self.params.get("max_query_seconds") or 0.0) >= 0:
            raise ParameterError(f"{self.name}: max_query_seconds must be >= 0 (0: the whole query)")
        if self.params.get("weighting", "none") not in WEIGHTINGS:
            raise ParameterError(f"{self.name}: weighting must be one of {', '.join(WEIGHTINGS)}, "
                             f"not {self.params['weighting']!r}")

    SEARCH_ONLY = ("max_query_seconds", "two_way", "match_scale", "hub", "poses")

    def cache_key(self):
        """Every parameter but ``max_query_seconds``, ``two_way``, ``match_scale``, ``hub`` and
        ``poses``, which only change the search."""
        return {k: self.params[k] for k in sorted(self.params) if k not in self.SEARCH_ONLY}

    def active_part(self, query):
        """The query to search: with ``max_query_seconds`` > 0 (subsequence mode) a longer query
        is searched by its most active window of that length (:func:`most_active_window`), so a
        long strip that starts and ends standing is matched by its action, and its search costs
        no more than a query of that length. 0 (the thesis's behaviour): the whole query."""
        seconds = float(self.params.get("max_query_seconds") or 0.0)
        data = query.data
        n = max(1, int(round(seconds * data.fps)))   # under half a frame (0.01 s) is one frame, not none
        if seconds <= 0 or self.params["mode"] != "subsequence" or data.frame_count <= n:
            return query
        a = most_active_window(data.positions, n)
        seg = data.segment(int(data.frame_map[a]), int(data.frame_map[a + n - 1]))
        return Query(seg, clip=query.clip, start=int(seg.frame_map[0]), end=int(seg.frame_map[-1]),
                     label=query.label)

    def match_limit(self, qdata, idx):
        """The match threshold on this query's normalised cost (one global value here; dtw_3d
        scales it by the query's pose spread)."""
        return self.threshold

    def row_weights(self, qdata, idx, w):
        """Per query frame weights of the local costs (subsequence mode): None (all 1) or, with
        ``weighting="motion"``, :func:`motion_weights` from the technique's own pose distance.
        Whole mode is the thesis's unweighted DTW."""
        if self.params["mode"] != "subsequence" or self.params.get("weighting", "none") == "none":
            return None
        n = qdata.frame_count
        return motion_weights(lambda a, b: self.frame_costs(qdata, idx, w, a, b), n, qdata.fps)

    def _joints(self, names, joints):
        """(selected library joint indices, their weights); the indices carry the joints' names."""
        idx = np.asarray(self.joint_indices_for(names, joints)).view(Selection)
        idx.names = [names[i] for i in idx]
        return idx, self.joint_weights(idx.names)

    def query_indices(self, qdata, idx):
        """Columns of the query's arrays for the selected library joints (matched by name)."""
        names = getattr(idx, "names", None)
        if names is None or len(names) != len(idx):
            return np.asarray(idx)
        missing = [n for n in names if n not in qdata.joint_names]
        if missing:
            raise ParameterError(f"{self.name}: the query has no joint(s) {', '.join(missing)}")
        return np.array([qdata.joint_names.index(n) for n in names])

    def joint_indices_for(self, names, joints):
        from ..body_parts import resolve_joints
        return resolve_joints(names, joints if joints is not None else self.default_joints)

    state_depends_on_joints = True

    def build_state(self, entries, joints):
        """``entries`` packed into :class:`Blocks` with their projection bounds (``.basis``, and
        ``.weights``, the joint weights the bounds use)."""
        names = self._names(entries[0])
        idx, w = self._joints(names, joints)
        lengths = [self._length(e) for e in entries]
        blocks = Blocks(lengths, lambda k: self.library_operands(entries[k].features, idx, w))
        sample = np.concatenate([self.bound_rows(b[3], w)[:: max(1, sum(lengths) // 20000)] for b in blocks.blocks])
        basis = projection_basis(sample, self.bound_rank)
        blocks.attach_bounds(lambda ops: self.bound_features(ops, basis, w))
        blocks.basis, blocks.weights = basis, w
        blocks.two_way = None
        if self._two_way_weight() > 0 and len(entries) > 2:
            blocks.two_way = TwoWayState(self, entries, idx, w, INDEX_FPS)
        return blocks

    def measured_joints(self, qdata, joints):
        """The joints to search: ``joints`` as given, but a query whose skeleton lacks joints
        (``MotionData.absent``: a lower-body BVH) is searched on the default joints it has, not on
        joints placed at rest."""
        absent = set(getattr(qdata, "absent", ()) or ())
        if joints is not None or not absent:
            return joints
        kept = [n for n in self.default_joints if n not in absent]
        return kept or None

    def _two_way_weight(self):
        if self.params["mode"] != "subsequence":
            return 0.0
        return float(self.params.get("two_way") or 0.0)

    def _hub_weight(self):
        return float(self.params.get("hub") or 0.0)

    def _pose_weight(self):
        return float(self.params.get("poses") or 0.0)

    def _candidates(self, top):
        """How many forward matches the fast path keeps for the two-way rescoring."""
        if top is None or self._two_way_weight() <= 0:
            return top
        return max(2 * top, self.TWO_WAY_CANDIDATES)

    # the forward shortlist the two-way scores re-rank: on the shared clips, precision at 10 of the
    # shortlist of 20 equals that of re-ranking every clip (0.637 and 0.640 for the clip queries)
    TWO_WAY_CANDIDATES = 20

    def _two_way(self, query, whole, matches, prepared, joints, top):
        """Forward matches rescored two ways (``two_way.py``), best first, the best ``top``; each
        match's decision stays the forward cost's against :meth:`match_limit` (standardised scores
        rank well but do not tell a match from a near miss: held-out F1 0.30 against 0.68,
        docs/generalisation.md).
        ``query`` is what the forward search searched (the active part), ``whole`` the query as
        given, in which the clips' active parts are searched. A query shorter than the clips'
        active parts (``max_query_seconds``) cannot hold one of them whole: the reverse weight
        shrinks in proportion."""
        r = self._two_way_weight()
        seconds = float(self.params.get("max_query_seconds") or 0.0)
        if seconds > 0:
            r *= min(1.0, whole.data.frame_count / (seconds * whole.data.fps))
        if r <= 0 or not matches:
            return matches if top is None else matches[:top]
        p = self.prepared(prepared, joints)
        state = p.state.two_way if p.state is not None else None
        if state is None:  # two clips or fewer: nothing to standardise against
            return matches if top is None else matches[:top]
        entries = p.entries
        idx, w = self._joints(self._names(entries[0]), joints)
        q_side = self.cost_side(self.features(query.data), self.query_indices(query.data, idx), w)
        rw = self.row_weights(query.data, idx, w)
        mu_q, sd_q = state.query_spread(self, q_side, rw, query.clip)
        at = {e.clip: k for k, e in enumerate(entries)}
        w_side = q_side if whole is query else self.cost_side(
            self.features(whole.data), self.query_indices(whole.data, idx), w)
        ks = [at[m.clip] for m in matches]
        back = state.reverse(self, ks, w_side)
        a = self._hub_weight()
        hub = np.zeros(len(ks))
        if a > 0:  # the clips' hubness (two_way.py), minus: a clip everything matches well falls
            state.hubness(self, ks, self._two_way_weight(), seconds)
            hub = a * state.hub[ks]
        poses = np.zeros(len(ks))
        if self._pose_weight() > 0:  # the order-free pose-set score (pose_sets.py)
            q_features = self.features(whole.data)
            poses = self._pose_weight() * state.poses(self, ks, q_features, query.clip)
        out = []
        for m, b, h, ps in zip(matches, back, hub, poses):
            s = (1 - r) * (m.score - mu_q) / sd_q + r * b - h + ps
            out.append(replace(m, score=float(s)))  # the decision stays the forward cost's
        out.sort(key=lambda m: m.score)
        return out if top is None else out[:top]

    def warm(self, prepared, joints=None, progress=None, stop=None):
        """Compute every clip's two-way values now (its reference statistics, and its hubness when
        ``hub`` > 0) rather than when a search first meets it; returns how many clips were
        computed (0 without two-way scores). ``progress(done, total)`` is called after each batch
        of WARM_BATCH clips; ``stop()`` true ends the work between batches, keeping what is done."""
        p = self.prepared(prepared, joints)
        state = p.state.two_way if p.state is not None else None
        if state is None or self._two_way_weight() <= 0:
            return 0
        a, r = self._hub_weight(), self._two_way_weight()
        seconds = float(self.params.get("max_query_seconds") or 0.0)
        todo = [k for k in range(len(p.entries)) if np.isnan(state.mu[k]) or (a > 0 and np.isnan(state.hub[k]))]
        done = 0
        for i in range(0, len(todo), WARM_BATCH):
            if stop is not None and stop():
                break
            batch = todo[i:i + WARM_BATCH]
            if a > 0:
                state.hubness(self, batch, r, seconds)
            else:
                state.statistics(self, batch)
            done += len(batch)
            if progress is not None:
                progress(done, len(todo))
        return done

    def _names(self, entry):
        names = entry.features.get("joint_names")
        if names is None:
            raise ParameterError(f"{self.name}: entry {entry.clip} has no joint names; re-index the library")
        return [str(s) for s in names]

    def _length(self, entry):
        return len(next(iter(v for k, v in entry.features.items() if k != "joint_names")))

    def search(self, query, prepared, top=10, joints=None):
        with one_search():  # the query's arrays are computed once for the whole search
            return self._search(query, prepared, top, joints)

    def _search(self, query, prepared, top, joints):
        joints = self.measured_joints(query.data, joints)
        whole = query
        query = self.active_part(query)
        if self.params["mode"] == "whole" or self.params["band"] is not None or top is None:
            entries = entries_of(prepared)
            if not entries:
                return []
            if self.params["mode"] == "whole":
                return self._search_whole(query, entries, top, joints)
            return self._search_plain(query, prepared, top, joints, whole)
        return self._two_way(query, whole, self._search_fast(query, prepared, self._candidates(top), joints),
                             prepared, joints, top)

    def _search_fast(self, query, prepared, top, joints):
        p = self.prepared(prepared, joints)
        entries, blocks = p.entries, p.state
        if not entries:
            return []
        names = self._names(entries[0])
        idx, w = self._joints(names, joints)
        variants = self.query_variants(query.data, names, idx, w)
        n = variants[0][1]
        rw = self.row_weights(query.data, idx, w)
        found = {}
        # float32 error of a path cost: n rows of at most max(r) times one cell's error (plus
        # the rounding of the products by r)
        scale = 1.0 if rw is None else float(rw.max()) * (1 + 4 * np.finfo(np.float32).eps)
        slack = n * scale * self.cell_error(blocks, variants)
        for local_cost, _, tag in variants:
            lb = clip_lower_bounds(blocks, bound_query(self.bound_features(local_cost.ops, blocks.basis, blocks.weights)),
                                   self.bound_to_cost, n, rw)
            lb = [np.maximum(b - slack, 0.0) for b in lb]
            if rw is not None:
                local_cost = _row_weighted(local_cost, rw.astype(np.float32))
            res = subsequence_search(blocks, local_cost, n, top, slack=slack, clip_bounds=lb)
            for k, (cost, end) in res.items():
                if k not in found or cost < found[k][0]:
                    found[k] = (cost, end, tag)
        # exact float64 rescoring of the candidates, then the best `top`
        scored = []
        for k, (cost32, end, tag) in found.items():
            scored.append(self._exact(query.data, entries[k], idx, w, tag, rw) + (k,))
        scored.sort(key=lambda t: t[0])
        if top is not None:
            scored = scored[:top]
        limit = self.match_limit(query.data, idx)
        return [self._match(entries[k], cost, n, path, limit) for cost, path, k in scored]

    def cell_error(self, blocks, variants):
        """Bound on the float32 error of one local cost (subclasses refine it)."""
        return 1e-5

    def _exact(self, qdata, entry, idx, w, mirror, rw=None):
        C = self.plain_cost(qdata, entry.features, idx, w, mirror)
        if rw is not None:
            C = C * rw[:, None]
        cost, path = dtw(C, subsequence=True, band=self.params["band"])
        return cost, path

    def _search_plain(self, query, prepared, top, joints, whole=None):
        """Float64 local costs and DP clip by clip, then the two-way rescoring of the same forward
        candidates as the fast path's (the reference for the fast path; also the path for a band
        and for ranking every clip). ``whole``: the query before its active part was cut."""
        found = self._forward_plain(query, prepared, self._candidates(top), joints)
        return self._two_way(query, whole or query, found, prepared, joints, top)

    def _forward_plain(self, query, entries, top, joints):
        entries = entries_of(entries)
        if not entries:
            return []
        names = self._names(entries[0])
        idx, w = self._joints(names, joints)
        mirrors = (False, True) if self.params["mirror"] else (False,)
        band = self.params["band"]
        n = query.data.frame_count
        rw = self.row_weights(query.data, idx, w)
        best = {}
        for k, e in enumerate(entries):
            for mi in mirrors:
                C = self.plain_cost(query.data, e.features, idx, w, mi)
                if rw is not None:
                    C = C * rw[:, None]
                if band is None:
                    acc = accumulate(C, True)
                    cost = float(acc[-1].min())
                    path = backtrack(acc, True) if top is None else None
                else:
                    cost, path = backtrack_banded(C, int(band))
                if k not in best or cost < best[k][0]:
                    best[k] = (cost, mi, path)
        order = sorted(best, key=lambda k: best[k][0])
        if top is not None:
            order = order[:top]
        res = []
        limit = self.match_limit(query.data, idx)
        for k in order:
            cost, mi, path = best[k]
            if path is None:
                cost, path = self._exact(query.data, entries[k], idx, w, mi, rw)
            res.append(self._match(entries[k], cost, n, path, limit))
        return res

    def _match(self, entry, cost, n, path, limit):
        score = cost / n
        j0, j1 = path[0][1], path[-1][1]
        return Match(entry.clip, score, bool(score <= limit), *frame_range(entry, j0, j1), entry.path)

    def _search_whole(self, query, entries, top, joints):
        names = self._names(entries[0])
        idx, w = self._joints(names, joints)
        mirrors = (False, True) if self.params["mirror"] else (False,)
        out = []
        for e in entries:
            best = None
            for mi in mirrors:
                C = self.plain_cost(query.data, e.features, idx, w, mi)
                cost, path = dtw(C, subsequence=False, band=self.params["band"])
                row = whole_row(cost, path)
                score = float(self.whole_coefficients @ row)
                if best is None or score < best[0]:
                    best = (score, path)
            score, path = best
            out.append(Match(e.clip, score, bool(score <= self.whole_threshold),
                             *frame_range(e, path[0][1], path[-1][1]), e.path))
        out.sort(key=lambda m: m.score)
        return out[:top] if top is not None else out
