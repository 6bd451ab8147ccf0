"""The held-out evaluation run: score tables of every query set for every method over a library
index, then the subject-disjoint folds of ``folds.py`` (used by ``evaluate --folds`` and
``bench/generalisation.py``).

Methods are technique labels: a technique name, optionally with parameters after ``/``
(``dtw_3d/weighting=none,mirror=false``), so that a parameter variant is one more table and its
choice is made on folds like any other.
"""

import json

from ..base import technique
from ...io_amc.clip import load_clip
from ..motion_data import motion_data
from .folds import Labelled
from .score_table import cached_table, query_set, rank_table

QUERY_SETS = ("tsv", "clips", "windows")


def parse_label(label):
    """(technique name, params) from ``name`` or ``name/key=value,key=value`` (JSON values)."""
    name, _, rest = label.partition("/")
    params = {}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        try:
            params[k] = json.loads(v)
        except json.JSONDecodeError:
            params[k] = v
    return name, params


class Tables:
    """Computes (or reads from ``cache_dir``) the score tables of a labelled library index."""

    def __init__(self, index, labels, tsv=None, cache_dir=None, progress=None, seed=None):
        self.index = index
        self.labels = labels
        known = index.clips()
        self.clip_ids = sorted(c for c in labels if c in known)
        self.tsv = [q for q in (tsv or []) if q.clip in known]
        self.cache_dir = cache_dir
        self.progress = progress
        self._clips = {}
        self._entries = {}
        self.frames = {c: (self.clip(c).frame_count, self.clip(c).fps) for c in self.clip_ids}
        self.seed = seed

    def clip(self, c):
        if c not in self._clips:
            f = self.index.clip_path(c)
            self._clips[c] = load_clip(f.path, f.asf)
        return self._clips[c]

    def query_data(self, s):
        return motion_data(self.clip(s.clip), self.index.fps, s.start, s.end)

    def entries(self, name, params):
        key = (name, json.dumps(params, sort_keys=True))
        if key not in self._entries:
            tech = technique(name, **params)
            keep = set(self.clip_ids)
            self._entries[key] = (tech, [e for e in self.index.entries(tech) if e.clip in keep])
        return self._entries[key]

    def segments(self, set_name):
        kw = {} if self.seed is None else {"seed": self.seed}
        return query_set(set_name, self.frames, tsv=self.tsv, **kw)

    def table(self, label, set_name):
        name, params = parse_label(label)
        tech, entries = self.entries(name, params)
        segs = self.segments(set_name)
        show = None if self.progress is None else (lambda d, n: self.progress(label, set_name, d, n))
        return cached_table(self.cache_dir, f"{label}-{set_name}", tech.cache_key() | {"_class": name,
                            "_search": {k: str(v) for k, v in tech.params.items()}}, entries, segs,
                            lambda: rank_table(tech, entries, segs, self.query_data, label, show))

    def labelled(self, labels, set_name, seeds=True):
        """A :class:`Labelled` of query set ``set_name`` for method ``labels`` (seed tables too)."""
        tables = {lb: self.table(lb, set_name) for lb in labels}
        seed = {lb: self.table(lb, "seeds") for lb in labels} if seeds else {}
        classes_of = {c: tuple(self.labels[c].classes) for c in self.clip_ids}
        subject_of = {c: (self.labels[c].subject or c.split("_")[0]) for c in self.clip_ids}
        unit_classes = {q.name: (q.cls,) for q in self.tsv} if set_name == "tsv" else None
        return Labelled(tables, classes_of, subject_of, seed, unit_classes=unit_classes)
