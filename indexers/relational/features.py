"""The relational-features technique (thesis chapter 3, after Müller et al.), registered as "features".

Per clip the index stores the frame feature codes and their F-segments (arrays only). A query is
turned into its own segment sequence and matched against the whole library at once:

* ``mode="exact"``: the thesis's exact hits by shifted inverted-list intersection (eq. 3.1);
  clips with hits come first (score 1 / (1 + hits)), every other clip scores 1.
* ``mode="fuzzy"``: the same on the cared features only (body part, ``care`` list): consecutive
  library segments that agree on those bits count as one (Müller's fuzzy hits).
* ``mode="ranked"`` (default): subsequence DTW of the query's segment sequence over every clip,
  local cost the fraction of cared feature bits that differ (optionally each query segment
  weighted by its share of the query's frames); score = accumulated cost / query segments (0 a
  perfect match, lower better), so every clip gets a graded score and a best location. With
  ``top=k`` the pruned search (``FSegmentIndex.dtw_top``) returns exactly the plain computation's
  top k (``_search_plain``) in a small fraction of its time.

A query of one frame (at the index rate) is one pose, one feature code: a segment of length 1,
matched like any other. A pose has no velocity and no past, so the features it cannot decide
(mueller39's velocity features, and with hysteresis those between their on and off thresholds;
thesis19 has neither) are left out of its mask; with nothing left such a query is refused.

``technique("features", feature_set="thesis19", mode="exact", hysteresis=False)`` is the thesis's
method; the defaults are the configuration that ranked best on the shared CMU labels.
"""


import numpy as np

from .. import params as checks
from ..base import Match, Technique
from ..registry import register
from ..entries import frame_range
from .inverted import FSegmentIndex, segment
from . import feature_sets as relational
from ...io_amc.errors import ParameterError


@register
class RelationalFeatures(Technique):
    name = "features"
    title = "Relational features (inverted lists, fuzzy and ranked)"
    summary = "Mueller-style boolean features with subsequence matching (fast)"
    localises = True
    higher_is_better = False
    defaults = {
        "feature_set": "thesis19",    # Table 3.1; or "mueller39" (Müller & Röder 2006)
        "hysteresis": True,           # on/off thresholds (mueller39 only; thesis19 has one each)
        "mode": "ranked",             # "exact" | "fuzzy" | "ranked"
        "weighting": "segments",      # ranked: every query segment alike, or "frames" (by duration)
        "care": None,                 # fuzzy/ranked: feature names to match (None = all of the part)
    }
    kinds = {"care": checks.OPTIONAL_NAMES}
    # One global match threshold for ranked scores (mean mismatch fraction) per feature set, never
    # per query: the value maximising the mean over the shared CMU queries of the F1 of
    # "score <= t" (default weighting), as printed by bench/features_map.py --sweep, rounded.
    # Exact/fuzzy modes: a match is a clip with a hit.
    THRESHOLDS = {"thesis19": 0.10, "mueller39": 0.15}
    threshold = THRESHOLDS["thesis19"]

    def __init__(self, **params):
        super().__init__(**params)
        p = self.params
        relational.feature_set(p["feature_set"])
        if p["mode"] not in ("exact", "fuzzy", "ranked"):
            raise ParameterError(f"features: mode must be exact, fuzzy or ranked, not {p['mode']!r}")
        if p["weighting"] not in ("frames", "segments"):
            raise ParameterError(f"features: weighting must be frames or segments, not {p['weighting']!r}")
        self.threshold = self.THRESHOLDS[p["feature_set"]]  # the ranked-mode threshold of this feature set

    def cache_key(self):
        """Only what changes the stored arrays (thesis19 has no off thresholds: hysteresis moot)."""
        p = self.params
        return {"feature_set": p["feature_set"], "hysteresis": bool(p["hysteresis"]) and p["feature_set"] == "mueller39"}

    @property
    def feature_names(self):
        return [f.name for f in relational.feature_set(self.params["feature_set"])]

    def codes(self, data):
        bits = relational.compute(data, self.params["feature_set"], self.params["hysteresis"])
        return relational.pack(bits)

    def features(self, data):
        codes = self.codes(data)
        starts, seg_codes = segment(codes)
        return {"codes": codes, "seg_starts": starts, "seg_codes": seg_codes,
                "n_features": np.array(len(self.feature_names), dtype=np.int64)}

    # --- query side ---------------------------------------------------------------------------
    def mask(self, data, joints=None):
        """uint64 mask of the features a query cares about (body part and ``care`` list)."""
        set_name = self.params["feature_set"]
        if joints is None:
            m = int(relational.full_mask(set_name))
        else:
            m = int(relational.part_mask(set_name, data.joint_names, self.joint_indices(data, joints)))
        care = self.params["care"]
        if care:
            names = self.feature_names
            unknown = [c for c in care if c not in names]
            if unknown:
                raise ParameterError(f"features: unknown feature(s) {', '.join(unknown)}; known: {', '.join(names)}")
            m &= sum(1 << names.index(c) for c in care)
        if m == 0:
            raise ParameterError(f"features: no {set_name} feature describes the body part {joints!r}")
        return np.uint64(m)

    def _pose_mask(self, mask, data):
        """The mask of a one-frame query: a single pose has no velocity (its velocity features read
        as off, while the same frame in a clip may be moving) and no past for hysteresis to hold, so
        the features it cannot decide are left out; refused when nothing else is left."""
        p = self.params
        unknown = relational.pose_unknown_mask(data, p["feature_set"], p["hysteresis"])
        static = np.uint64(mask & ~unknown)
        if static == 0:
            raise ParameterError(f"features: a query of one frame has no velocity, and every {p['feature_set']} "
                                 f"feature it would be matched on measures one (or lies between its on and off "
                                 f"thresholds); give a query of at least 2 frames at {data.fps:g} frames/s "
                                 f"({1 / data.fps:.3g} s or more)")
        return static

    def build_state(self, entries, joints):
        """The concatenated F-segment index of ``entries`` with its clip-level inverted lists (the
        same for every body part: a part is a mask over the codes)."""
        n = self.feature_names
        for e in entries:
            nf = int(e.features.get("n_features", len(n)))
            if nf != len(n):
                raise ParameterError(f"features: entry {e.clip} has {nf} features, this technique "
                                 f"{len(n)} ({self.params['feature_set']}); re-index the library")
        index = FSegmentIndex([e.features["seg_codes"] for e in entries],
                              [e.features["seg_starts"] for e in entries],
                              [len(e.features["codes"]) for e in entries])
        index.codes_clips()
        return index

    def search(self, query, prepared, top=10, joints=None):
        return self._search(query, prepared, top, joints, pruned=True)

    def _search_plain(self, query, entries, top=10, joints=None):
        """The plain full computation (every clip's DTW, then sort): the reference the pruned
        top-k search must equal."""
        return self._search(query, entries, top, joints, pruned=False)

    def _search(self, query, prepared, top, joints, pruned):
        p = self.prepared(prepared, joints)
        entries, index = p.entries, p.state
        if not entries:
            return []
        if top is not None and top <= 0:  # 0 means all, as on the command line
            top = None
        data = query.data
        mask = self.mask(data, joints)
        codes = self.codes(data)
        if len(codes) == 1:
            mask = self._pose_mask(mask, data)
        codes = codes & mask
        trim = relational.edge_rows(self.params["feature_set"], data.fps)
        if len(codes) > 4 * trim:  # drop the rows with one-sided velocities (see edge_rows)
            codes = codes[trim:len(codes) - trim]
        starts, qcodes = segment(codes)
        frames = np.diff(np.append(starts, len(codes)))
        full = relational.full_mask(self.params["feature_set"])
        lib = index if mask == full else index.masked(mask)
        mode = self.params["mode"]
        if mode == "ranked":
            # frame weighting w_n = frames_n * N / total: DTW on the whole-number costs
            # frames_n * bits (same optimum, exact sums), scores rescaled by N / total after
            w, scale = None, 1.0
            if self.params["weighting"] == "frames":
                w, scale = frames.astype(np.int64), len(frames) / max(int(frames.sum()), 1)
            if pruned and top is not None and top < len(entries):  # bounds skip what cannot enter
                best, s, f, l = lib.dtw_top(qcodes, mask, top, w)
                score = np.full(len(entries), np.inf)
                first = np.full(len(entries), -1, dtype=np.int64)
                last = first.copy()
                score[best], first[best], last[best] = s, f, l
            else:
                score, first, last = lib.dtw(qcodes, mask, w)
            score = score * scale
            matched = score <= self.threshold
        else:
            if mode == "fuzzy":  # Müller's fuzzy hits on the full library, masked per element
                hits, ends = index.fuzzy_hits(qcodes, mask)
                lib = index
            else:  # eq. 3.1 on the library seen through the mask
                hits = lib.exact_hits(qcodes)
                ends = hits + len(qcodes) - 1
            clip = lib.clip[hits]
            count = np.bincount(clip, minlength=len(entries))
            score = 1.0 / (1.0 + count)
            first = np.full(len(entries), -1, dtype=np.int64)
            last = np.full(len(entries), -1, dtype=np.int64)
            # first hit of each clip as its location
            order = np.argsort(clip, kind="stable")
            u, at = np.unique(clip[order], return_index=True)
            first[u], last[u] = hits[order][at], ends[order][at]
            matched = count > 0
        ranking = np.argsort(score, kind="stable")
        if top is not None:
            ranking = ranking[:top]
        out = []
        for c in ranking:
            e = entries[c]
            start = end = None
            if first[c] >= 0:
                start, end = frame_range(e, lib.rows[first[c]], lib.ends[last[c]])
            out.append(Match(e.clip, float(score[c]), bool(matched[c]), start, end, e.path))
        return out
