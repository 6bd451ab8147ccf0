"""Fusion of several techniques' rankings, registered as "fusion".

Each member technique (default: DTW-3D, PCA-SVD and relational features) ranks the library on
its own. ``combine="scores"`` (the default) adds the members' standard scores: for each
query, a member's goodness (its score, negated for a distance) minus its mean over the member's
best STAT_DEPTH (50) clips, over their standard deviation (the query's own clip left out,
:func:`standard_scores`), times the member's weight. The default members and weights (DTW-3D 1, PCA-SVD 0.5, features 0.1;
DTW-Quat 0) were chosen on held-out subject folds (docs/generalisation.md): DTW-3D decides the
order and the others move clips whose DTW-3D scores are close. Standard scores keep how far apart a member puts
two clips, which ranks throw away. ``combine="ranks"`` is the reciprocal rank fusion of the earlier
default, sum_m w_m / (k + rank_m) (Cormack, Clarke and Buettcher 2009), higher is better.

Pseudo-relevance feedback (``feedback`` = 1 seed, on by default): the best clip other than the
query's own is taken as relevant, and the middle ``feedback_seconds`` (4 s) of that clip is
searched as a second query; its fused scores are added with weight ``feedback_weight``. The labels
say what a clip is about, not where, and so does the middle of the seed clip: it brings in clips
like the seed as a whole, not only like the frames that matched (searching those again adds almost
nothing: docs/evaluation.md). Clips start and end standing, so the middle is where the action
most likely is. The seed keeps its place at the top: the members rank it first for its own middle.

Ranks are competition ranks (1 + the number of strictly better clips), so ties do not depend on
list order. With ``top`` set the members are asked for their top ``depth`` clips only (at least
STAT_DEPTH + 1, whose scores give the standard scores' statistics), and the depth grows until the
fused top is certain: every clip of the top has all its ranks or scores, and no clip outside can
reach it (an unlisted clip's rank is at least the list's last rank, its score at most the last
score). The result equals the fusion of complete rankings.

A clip matches when its most reliable member says so (``decisions="best"``: the first member in
``DECISION_ORDER``, dtw_3d for the default members, whose decisions have the best F1 on held-out
subject folds: 0.740 against 0.696 for the members' majority, docs/generalisation.md);
``decisions="majority"`` (the earlier rule) asks most members, a member's name asks that member.
The frame range comes from the member that ranks the clip highest among those that localise.
Both come from the user's query alone, not from the feedback query.

The library index stores no features of its own for fusion: it builds and caches the members'
(:meth:`stored_techniques`) and joins their entries (``LibraryIndex.entries``).
"""

import re
from dataclasses import dataclass

import numpy as np

from ..io_amc.errors import MotionIndexError, ParameterError
from .base import Match, Prepared, Query, Technique
from .dtw.per_search import one_search
from .entries import frame_range
from .motion_data import INDEX_FPS
from .registry import TECHNIQUES, load_all, register

DEFAULT_MEMBERS = "dtw_3d,pca_svd,features"
# the members' weights when ``weights`` is empty and ``combine="scores"`` (1 for any other member),
# chosen on held-out subject folds (docs/generalisation.md); reciprocal rank fusion weighs all 1
SCORE_WEIGHTS = {"dtw_3d": 1.0, "pca_svd": 0.5, "features": 0.1}


def _items(text):
    """A list parameter's items: comma or "+" separated (a bench label keeps commas for its own)."""
    return [n.strip() for n in re.split(r"[,+]", str(text))]


def member_names(text):
    names = [n for n in _items(text) if n]
    if not names:
        raise ParameterError("fusion: members must name at least one technique")
    if len(set(names)) != len(names):
        raise ParameterError(f"fusion: members repeat a technique: {text}")
    return names


def member_weights(text, names, defaults=None):
    """The members' weights from ``text`` ("1,1,2" or "1+1+2", in member order; "" or None: each
    member's weight in ``defaults``, else 1)."""
    if text is None or not str(text).strip():
        return [float((defaults or {}).get(n, 1.0)) for n in names]
    try:
        weights = [float(w) for w in _items(text)]
    except ValueError:
        raise ParameterError(f"fusion: weights must be numbers, one per member ({', '.join(names)}), "
                             f"not {text!r}") from None
    if len(weights) != len(names) or not all(0.0 <= w <= 1e6 for w in weights) or not any(weights):
        raise ParameterError(f"fusion: weights must be {len(names)} numbers from 0 to 1e6, one per member "
                             f"({', '.join(names)}), not all 0, not {text!r}")
    return weights


def decision_member(names, decisions):
    """The member of ``names`` whose match decisions a fusion's ``decisions`` takes, or None for
    the members' majority: ``"best"`` is the first of ``Fusion.DECISION_ORDER`` among them."""
    if decisions == "best":
        return next((n for n in Fusion.DECISION_ORDER if n in names), None)
    if decisions == "majority":
        return None
    if decisions not in names:
        raise ParameterError(f"fusion: decisions must be best, majority or a member "
                             f"({', '.join(names)}), not {decisions!r}")
    return decisions


COMBINE = ("ranks", "scores")


STAT_DEPTH = 50   # standard scores: a member's mean and deviation are over its best 50 clips


def standard_rows(good, own):
    """Standard scores of a goodness table (a row a query, higher better): (g - mean) / sd, the
    mean and deviation over each row's best STAT_DEPTH finite values other than the query's own
    clip (``own``, a bool mask), so that they need only the top of a ranking; an unranked clip
    (not finite) gets the row's worst; 0 where the deviation is undefined (fewer than 2 clips, or
    all tied to rounding)."""
    g = np.asarray(good, np.float64)
    ok = np.isfinite(g) & ~np.asarray(own, bool)
    top = -np.sort(np.where(ok, -g, np.inf), axis=1)[:, :STAT_DEPTH]   # best first, -inf padding
    fin = np.isfinite(top)
    cnt = fin.sum(axis=1, keepdims=True)
    mu = np.where(fin, top, 0.0).sum(axis=1, keepdims=True) / np.maximum(cnt, 1)
    sd = np.sqrt(np.where(fin, (top - mu) ** 2, 0.0).sum(axis=1, keepdims=True) / np.maximum(cnt, 1))
    low = np.where(np.isfinite(g), g, np.inf).min(axis=1, keepdims=True)
    fine = (cnt >= 2) & (sd > 1e-12 * np.maximum(1.0, np.abs(mu)))
    safe = np.where(fine, sd, 1.0)
    z = np.where(np.isfinite(g), (g - mu) / safe, (low - mu) / safe)
    return np.where(fine, z, 0.0)


def standard_scores(scores, higher_is_better, own=None):
    """:func:`standard_rows` of one member's ranking of one query (a score a clip; a distance is
    negated into a goodness)."""
    g = np.asarray(scores, np.float64) * (1.0 if higher_is_better else -1.0)
    own = np.zeros(len(g), bool) if own is None else np.asarray(own, bool)
    return standard_rows(g[None], own[None])[0]


def competition_ranks(scores, higher_is_better=False):
    """1 + the number of strictly better scores, for scores listed best first."""
    s = -np.asarray(scores, np.float64) if higher_is_better else np.asarray(scores, np.float64)
    return 1 + np.searchsorted(s, s, side="left")


@dataclass(frozen=True)
class MemberJoints:
    """The joints of a fusion search when its members search the query on different joints
    (:meth:`Fusion.measured_joints`): ``given``, the joints as given (the feedback seeds are
    searched on them), and ``members``, the joints each member searches the query on."""

    given: object
    members: tuple


class MemberViews(list):
    """A fusion's prepared state: each member's :class:`Prepared` view for the joints it searches the
    query on, and ``seeds``: the views for the joints the feedback seeds are searched on (the same
    objects where those are the same joints; None without feedback)."""

    seeds = None


@register
class Fusion(Technique):
    name = "fusion"
    title = "Fusion (DTW-3D + PCA-SVD + features)"
    summary = "Fusion of DTW 3-D points, PCA-SVD and relational features (best mean AP, slower)"
    localises = True
    higher_is_better = True
    # k (combine="ranks"): 60 is the usual reciprocal-rank constant; on the shared labels any k from 5 to 60 is within
    # 0.01 mean AP of k = 10 on the example queries (bench/fusion_map.py --sweep); feedback = 0
    # is fusion without feedback
    defaults = {"members": DEFAULT_MEMBERS, "weights": "", "k": 10.0, "feedback": 1,
                "feedback_weight": 1.0, "feedback_seconds": 4.0, "decisions": "best", "combine": "scores"}
    limits = {"k": (0, 1e6), "feedback": (0, 10), "feedback_weight": (0, 100), "feedback_seconds": (0.1, 600)}
    threshold = None  # decisions are a member's or the members' majority, not a threshold on the fused score
    # Members by the F1 of their match decisions on held-out subject folds, best first
    # (docs/generalisation.md): ``decisions="best"`` takes the first of them that is a member.
    DECISION_ORDER = ("dtw_3d", "dtw_quat", "features", "pca_svd", "ppca")
    first_depth = 50  # with top set: members list max(4 top, first_depth) clips, then 4x more

    def __init__(self, **params):
        super().__init__(**params)
        load_all()
        names = member_names(self.params["members"])
        unknown = [n for n in names if n not in TECHNIQUES or n == self.name]
        if unknown:
            raise ParameterError(f"fusion: cannot fuse {', '.join(unknown)}; choose from "
                             f"{', '.join(n for n in sorted(TECHNIQUES) if n != self.name)}")
        if not float(self.params["k"]) >= 0:
            raise ParameterError(f"fusion: k must be >= 0, not {self.params['k']}")
        if int(self.params["feedback"]) != self.params["feedback"] or int(self.params["feedback"]) < 0:
            raise ParameterError(f"fusion: feedback must be a whole number of seed clips >= 0, not {self.params['feedback']}")
        if not float(self.params["feedback_weight"]) >= 0 or not float(self.params["feedback_seconds"]) > 0:
            raise ParameterError("fusion: feedback_weight must be >= 0 and feedback_seconds > 0")
        self.members = [TECHNIQUES[n]() for n in names]
        self.weights = member_weights(self.params["weights"], names,
                                      SCORE_WEIGHTS if self.params["combine"] == "scores" else None)
        if self.params["combine"] not in COMBINE:
            raise ParameterError(f"fusion: combine must be {' or '.join(COMBINE)}, not {self.params['combine']!r}")
        d = decision_member(names, self.params["decisions"])
        self.decider = None if d is None else names.index(d)

    def stored_techniques(self):
        return list(self.members)

    def warm(self, prepared, joints=None, progress=None, stop=None):
        """Every member's :meth:`warm` on its own prepared views (dtw_3d's two-way values); the
        number of clips computed, summed over the members."""
        p = self.prepared(prepared, joints)
        given, own = self._split(joints)
        return sum(m.warm(view, j, progress=progress, stop=stop)
                   for m, view, j in self._views(p.state, own, given) if hasattr(m, "warm"))

    def _views(self, views, own, given):
        """(member, view, its joints) of every view in ``views`` (a :class:`MemberViews`), each once."""
        if not views:
            return []
        out = list(zip(self.members, views, own))
        out += [(m, s, given) for m, s, v in zip(self.members, views.seeds or (), views) if s is not v]
        return out

    def cache_key(self):
        return {"members": [[m.name, m.cache_key()] for m in self.members]}

    def features(self, data):
        """``{member name: member features}`` (kept in memory; the cache stores the members')."""
        return {m.name: m.features(data) for m in self.members}

    state_depends_on_joints = True

    def measured_joints(self, qdata, joints):
        """``joints`` as given when every member searches ``qdata`` on them; else a
        :class:`MemberJoints` of the joints each member searches it on (dtw_3d: the default joints a
        lower-body BVH has, :meth:`Technique.measured_joints`), so that the library prepares and keeps
        the members' views for those joints rather than each search preparing them again."""
        if isinstance(joints, MemberJoints):
            return joints
        own = tuple(m.measured_joints(qdata, joints) for m in self.members)
        if all(repr(j) == repr(joints) for j in own):
            return joints
        return MemberJoints(joints, own)

    def _split(self, joints):
        """(the joints as given, the joints of each member) of plain joints or a :class:`MemberJoints`."""
        if isinstance(joints, MemberJoints):
            return joints.given, tuple(joints.members)
        return joints, (joints,) * len(self.members)

    def prepare(self, entries, joints=None, motion=None):
        """The members' own :class:`Prepared` views of the joined ``entries`` (the state, a
        :class:`MemberViews`): each member's for its joints (``joints`` a :class:`MemberJoints`:
        :meth:`measured_joints`), and, with feedback and the library's ``motion`` source (which
        gives the seeds' frames), the views for the joints as given that the seeds (library clips)
        are searched on (the same view where they are the same joints)."""
        entries = list(entries)
        if not entries:
            return Prepared(self.prepare_key(joints), entries, joints, None, motion)
        given, own = self._split(joints)
        views = MemberViews(m.prepare([_view(e, m.name) for e in entries], j, motion)
                            for m, j in zip(self.members, own))
        if int(self.params["feedback"]) and motion is not None:
            views.seeds = [v if v.key == m.prepare_key(given) else m.prepare(v.entries, given, motion)
                           for m, v in zip(self.members, views)]
        return Prepared(self.prepare_key(joints), entries, joints, views, motion)

    def _search_plain(self, query, prepared, top, joints):
        """The reference: the same fusion of the members' complete rankings, cut to ``top``."""
        return self._search(query, prepared, top, joints, complete=True)

    def search(self, query, prepared, top=10, joints=None):
        """Fused ranking; feedback seeds need the library's motion source (``prepared.motion``,
        given by :class:`LibraryIndex`): without one there is no feedback."""
        return self._search(query, prepared, top, joints, complete=False)

    def _search(self, query, prepared, top, joints, complete):
        with one_search():  # the members' query arrays are computed once for the whole fusion
            return self._fused_search(query, prepared, top, joints, complete)

    def _fused_search(self, query, prepared, top, joints, complete):
        joints = self.measured_joints(query.data, joints)
        p = self.prepared(prepared, joints)
        entries = p.entries
        if not entries:
            return []
        views = p.state
        joints = self._split(joints)[0]   # each member measures each query itself (_rank)
        memo = {}
        groups = [(1.0, query)]
        seeds = int(self.params["feedback"]) if p.motion is not None else 0
        if seeds:  # the best clips other than the query's own (which would repeat the query)
            by_clip = {e.clip: e for e in entries}
            first = self._rank(groups, views, seeds + bool(query.clip), joints, memo, complete)
            for s in [s for s in first if s.clip != query.clip][:seeds]:
                seed = self._seed_query(query, by_clip[s.clip], p.motion)
                if seed is not None:
                    groups.append((float(self.params["feedback_weight"]), seed))
        return self._rank(groups, views, top, joints, memo, complete)

    def _seed_query(self, query, entry, motion):
        """The middle ``feedback_seconds`` of a top clip (all of it when shorter), from the library's
        ``motion`` source, as a query that leaves out the same clip as ``query``; None when its
        motion cannot be had (a file gone or changed since it was indexed)."""
        rows = len(entry.frame_map)
        fps = getattr(query.data, "fps", None) or INDEX_FPS
        n = min(rows, max(1, int(round(float(self.params["feedback_seconds"]) * fps))))
        start, end = frame_range(entry, (rows - n) // 2, (rows - n) // 2 + n - 1)
        try:
            data = motion(entry, start, end, fps)
        except (OSError, MotionIndexError):
            return None
        return Query(data, clip=query.clip, start=start, end=end, label=f"{entry.clip}:{start}-{end}")

    def _rank(self, groups, views, top, joints, memo, complete=False):
        """Fused matches of weighted queries, best first; the depth grows until they are certain
        (``complete``: every member ranks every clip, the reference)."""
        n = len(views[0].entries)
        scores = self.params["combine"] == "scores"
        first = max(self.first_depth, STAT_DEPTH + 1) if scores else self.first_depth  # + the own clip
        depth = n if top is None or complete else min(n, max(4 * int(top), first))
        while True:
            lists = []
            for _, q in groups:
                key = (id(q), depth)
                if key not in memo:
                    memo[key] = [self._member_search(m, q, v, depth, j)
                                 for m, (v, j) in zip(self.members, self._member_views(views, q, joints))]
                lists.append(memo[key])
            weights = [w for w, _ in groups]
            result = (self._fuse_scores(lists, weights, groups[0][1].clip, n, depth, top) if scores
                      else self._fuse(lists, weights, n, depth, top))
            if result is not None:
                return result
            depth = min(n, 4 * depth)

    def _member_search(self, member, query, view, depth, joints):
        """One member's matches; a query the member refuses (too short for pca_svd's segment
        models, say) is refused as fusion's, naming the member and what to do."""
        try:
            return member.search(query, view, top=depth, joints=joints)
        except ParameterError as e:
            others = [m.name for m in self.members if m is not member]
            hint = f" (members={','.join(others)})" if others else ""
            raise ParameterError(f"fusion: its member {e}; search with another technique, or fuse "
                                 f"members that take this query{hint}") from None

    def _member_views(self, views, query, joints):
        """Per member: (the prepared view, the joints) it searches ``query`` with (the joints
        :meth:`Technique.measured_joints` gives for it): the view prepared for them, of the
        user's query or of the seeds; else (a seed that is itself a lower-body clip) the seeds'
        view, which the member prepares again for the search, as before."""
        out = []
        for i, m in enumerate(self.members):
            j = m.measured_joints(query.data, joints)
            kept = [views[i]] + ([views.seeds[i]] if views.seeds else [])
            want = m.prepare_key(j)
            out.append((next((v for v in kept if v.key == want), kept[-1]), j))
        return out

    def _fuse(self, lists, weights, n, depth, top):
        """Fused matches best first, or None when the lists are too short to be certain.
        ``lists[g][m]`` is member m's ranking for query g, whose ranks count ``weights[g]``; the
        decisions and frame ranges come from query 0 (the user's)."""
        k = float(self.params["k"])
        slots, known = self._known(lists)
        best, worst = {}, {}  # per slot: the best and worst rank a clip it did not list can have
        for g, mi in slots:
            ms = lists[g][mi]
            if depth >= n or len(ms) >= n:
                best[g, mi] = worst[g, mi] = None  # complete: an unlisted clip is not ranked (adds 0)
            else:  # after every listed clip that is strictly better than the last one
                best[g, mi], worst[g, mi] = (known[ms[-1].clip][g, mi][0] if ms else 1), n

        def fused(clip, unlisted):
            got = known.get(clip, {})
            ranks = [(weights[s[0]] * self.weights[s[1]], got[s][0] if s in got else unlisted[s]) for s in slots]
            return sum(w / (k + r) for w, r in ranks if r is not None)

        low = {c: fused(c, worst) for c in known}
        order = sorted(known, key=lambda c: (-low[c], c))
        cut = order if top is None else order[:top]
        if any(w is not None for w in worst.values()):
            # certain when the top clips have all their ranks (so their scores are exact) and no
            # other clip, listed somewhere or nowhere, could reach the last of them
            if not all(len(known[c]) == len(slots) for c in cut) or _reachable(cut, order, n, low,
                                                                                 lambda c: fused(c, best)):
                return None
        return self._matches(cut, known, low)

    def _fuse_scores(self, lists, weights, own_clip, n, depth, top):
        """``combine="scores"``: the weighted sum of every member's :func:`standard_scores` for
        every query, best first, or None when the lists are too short to be certain (as
        :meth:`_fuse`: the top clips have all their scores and no other clip can reach them; a
        clip a member did not list scores at most as its last listed one)."""
        slots, known = self._known(lists)
        z, worst, best = {}, {}, {}   # per slot: the scores, and what an unlisted clip scores at worst, at best
        for g, mi in slots:
            ms = lists[g][mi]
            v = standard_scores([x.score for x in ms], self.members[mi].higher_is_better,
                                np.array([x.clip == own_clip for x in ms], bool))
            z[g, mi] = dict(zip((x.clip for x in ms), v.tolist()))
            if depth >= n or len(ms) >= n:   # complete: an unlisted clip was not ranked (its worst)
                worst[g, mi] = best[g, mi] = float(v.min()) if len(v) else 0.0
            else:                            # at most the last listed clip's score
                worst[g, mi], best[g, mi] = -np.inf, float(v[-1]) if len(v) else 0.0

        def fused(clip, unlisted):
            total = 0.0
            for s in slots:
                w = weights[s[0]] * self.weights[s[1]]
                if w:   # (a member of weight 0 counts for nothing, listed or not)
                    total += w * z[s].get(clip, unlisted[s])
            return total

        exact = {c: fused(c, worst) for c in known}
        order = sorted(known, key=lambda c: (-exact[c], c))
        cut = order if top is None else order[:top]
        if worst != best:   # a list is not complete: certain when the top is exact and out of reach
            if not all(np.isfinite(exact[c]) for c in cut) or _reachable(cut, order, n, exact,
                                                                         lambda c: fused(c, best)):
                return None
        return self._matches(cut, known, exact)

    def _known(self, lists):
        """The (query, member) slots, and {clip: {slot: (competition rank, match)}}."""
        slots = [(g, mi) for g in range(len(lists)) for mi in range(len(self.members))]
        known = {}
        for g, mi in slots:
            ms = lists[g][mi]
            for x, r in zip(ms, competition_ranks([x.score for x in ms], self.members[mi].higher_is_better)):
                known.setdefault(x.clip, {})[g, mi] = (int(r), x)
        return slots, known

    def _matches(self, cut, known, score):
        """Matches of clips ``cut`` with fused ``score``: decisions and frame ranges from the
        user's query (slot group 0), as the class docstring says."""
        out = []
        m = len(self.members)
        for c in cut:
            own = {mi: v for (g, mi), v in known[c].items() if g == 0}
            if self.decider is None:
                match = 2 * sum(1 for _, x in own.values() if x.match) > m
            else:
                match = self.decider in own and own[self.decider][1].match
            local = sorted((r, i) for i, (r, x) in own.items() if self.members[i].localises and x.start is not None)
            where = own[local[0][1]][1] if local else None
            any_match = next(iter(known[c].values()))[1]
            out.append(Match(c, float(score[c]), bool(match), where.start if where else None,
                             where.end if where else None, any_match.path))
        return out


def _reachable(cut, order, n, score, bound):
    """Whether a clip outside the fused top ``cut`` (listed in ``order`` or, when ``order`` has
    fewer than ``n`` clips, listed nowhere: ``bound(None)``) could reach its last score, its
    ``bound`` being the most it can score."""
    rivals = [bound(c) for c in order[len(cut):]] + ([bound(None)] if len(order) < n else [])
    return bool(cut and rivals and score[cut[-1]] <= max(rivals))


def _view(entry, member):
    from .entries import Entry
    return Entry(entry.clip, entry.path, entry.features[member], entry.frame_map, entry.frames,
                 entry.description, entry.classes, entry.content)
