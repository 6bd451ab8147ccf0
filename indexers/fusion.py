"""Rank fusion of several techniques, registered as "fusion".

Each member technique (default: relational features, DTW-Quat, DTW-3D) ranks the library on its
own; a clip's fused score is the reciprocal rank fusion sum_m 1 / (k + rank_m) (Cormack, Clarke
and Buettcher 2009), higher is better. The members look at different things (boolean relations
between body parts, joint rotations, 3-D point clouds), so their mistakes differ and a clip that
all of them place high is a safe bet: on the shared CMU labels fusion ranks better than any
member, on the example queries and on the larger leave-one-out clip queries (README,
``bench/fusion_map.py``).

Ranks are competition ranks (1 + the number of strictly better clips), so ties do not depend on
list order. With ``top`` set the members are asked for their top ``depth`` clips only, and the
depth grows until the fused top is certain: every clip of the top has all its ranks, and no clip
outside can reach its scores (an unlisted clip's rank is at least the list's last rank). The
result equals the fusion of complete rankings.

A clip matches when most members say it matches (each member's own global threshold); the
frame range comes from the member that ranks the clip highest among those that localise.

The library index stores no features of its own for fusion: it builds and caches the members'
(:meth:`stored_techniques`) and joins their entries (``LibraryIndex.entries``).
"""

import numpy as np

from .base import Match, Technique, register, TECHNIQUES

DEFAULT_MEMBERS = "features,dtw_quat,dtw_3d"


def member_names(text):
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if not names:
        raise ValueError("fusion: members must name at least one technique")
    if len(set(names)) != len(names):
        raise ValueError(f"fusion: members repeat a technique: {text}")
    return names


def competition_ranks(scores, higher_is_better=False):
    """1 + the number of strictly better scores, for scores listed best first."""
    s = -np.asarray(scores, np.float64) if higher_is_better else np.asarray(scores, np.float64)
    return 1 + np.searchsorted(s, s, side="left")


@register
class Fusion(Technique):
    name = "fusion"
    title = "Rank fusion (features + DTW-Quat + DTW-3D)"
    localises = True
    higher_is_better = True
    # k: 60 is the usual reciprocal-rank constant; on the shared labels any k from 5 to 60 is within
    # 0.01 mean AP of k = 10 on the example queries (bench/fusion_map.py --sweep)
    defaults = {"members": DEFAULT_MEMBERS, "k": 10.0}
    threshold = None  # decisions are the members' majority, not a threshold on the fused score
    first_depth = 50  # with top set: members list max(4 top, first_depth) clips, then 4x more

    def __init__(self, **params):
        super().__init__(**params)
        from . import load_all
        load_all()
        names = member_names(self.params["members"])
        unknown = [n for n in names if n not in TECHNIQUES or n == self.name]
        if unknown:
            raise ValueError(f"fusion: cannot fuse {', '.join(unknown)}; choose from "
                             f"{', '.join(n for n in sorted(TECHNIQUES) if n != self.name)}")
        if not float(self.params["k"]) >= 0:
            raise ValueError(f"fusion: k must be >= 0, not {self.params['k']}")
        self.members = [TECHNIQUES[n]() for n in names]
        self._views = None

    def stored_techniques(self):
        return list(self.members)

    def cache_key(self):
        return {"members": [[m.name, m.cache_key()] for m in self.members]}

    def features(self, data):
        """``{member name: member features}`` (kept in memory; the cache stores the members')."""
        return {m.name: m.features(data) for m in self.members}

    def member_entries(self, entries):
        """One entry list per member, views of the joined entries (kept while ``entries`` is the
        same list, so the members' own per-list preparation is reused)."""
        if self._views is not None and self._views[0] is entries:
            return self._views[1]
        views = [[_view(e, m.name) for e in entries] for m in self.members]
        self._views = (entries, views)
        return views

    def prepare(self, entries):
        """Let the members prepare their views of ``entries`` (DTW packs its blocks)."""
        for m, v in zip(self.members, self.member_entries(entries)):
            if hasattr(m, "prepare"):
                m.prepare(v)

    def _search_plain(self, query, entries, top, joints):
        """The reference: the fusion of the members' complete rankings, cut to ``top``."""
        lists = [m.search(query, v, top=None, joints=joints)
                 for m, v in zip(self.members, self.member_entries(entries))]
        return self._fuse(lists, len(entries), len(entries), top)

    def search(self, query, entries, top=10, joints=None):
        if not entries:
            return []
        n = len(entries)
        views = self.member_entries(entries)
        depth = n if top is None else min(n, max(4 * int(top), self.first_depth))
        while True:
            lists = [m.search(query, v, top=depth, joints=joints) for m, v in zip(self.members, views)]
            result = self._fuse(lists, n, depth, top)
            if result is not None:
                return result
            depth = min(n, 4 * depth)

    def _fuse(self, lists, n, depth, top):
        """Fused matches best first, or None when the lists are too short to be certain."""
        k = float(self.params["k"])
        m = len(self.members)
        known = {}          # clip -> {member: (rank, match)}
        best, worst = [], []  # per member: the best and worst rank a clip it did not list can have
        for mi, (member, ms) in enumerate(zip(self.members, lists)):
            ranks = competition_ranks([x.score for x in ms], member.higher_is_better)
            if depth >= n or len(ms) >= n:
                best.append(None)  # complete: an unlisted clip is not ranked at all (adds 0)
                worst.append(None)
            else:  # after every listed clip that is strictly better than the last one
                best.append(int(ranks[-1]) if len(ms) else 1)
                worst.append(n)
            for x, r in zip(ms, ranks):
                known.setdefault(x.clip, {})[mi] = (int(r), x)

        def fused(clip, unlisted):
            got = known.get(clip, {})
            ranks = [got[i][0] if i in got else unlisted[i] for i in range(m)]
            return sum(1.0 / (k + r) for r in ranks if r is not None)

        low = {c: fused(c, worst) for c in known}
        order = sorted(known, key=lambda c: (-low[c], c))
        cut = order if top is None else order[:top]
        if any(w is not None for w in worst):
            # certain when the top clips have all their ranks (so their scores are exact) and no
            # other clip, listed somewhere or nowhere, could reach the last of them
            if not all(len(known[c]) == m for c in cut):
                return None
            rivals = [fused(c, best) for c in order[len(cut):]]
            if len(known) < n:
                rivals.append(fused(None, best))
            if cut and rivals and low[cut[-1]] <= max(rivals):
                return None
        out = []
        for c in cut:
            got = known[c]
            votes = sum(1 for _, x in got.values() if x.match)
            local = sorted((r, i) for i, (r, x) in got.items() if self.members[i].localises and x.start is not None)
            where = got[local[0][1]][1] if local else None
            out.append(Match(c, low[c], bool(2 * votes > m), where.start if where else None,
                             where.end if where else None, next(iter(got.values()))[1].path))
        return out


def _view(entry, member):
    from .entries import Entry
    return Entry(entry.clip, entry.path, entry.features[member], entry.frame_map, entry.frames,
                 entry.description, entry.classes)
