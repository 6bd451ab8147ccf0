"""A tiny technique for the library, cache and CLI tests: the mean pose relative to the root.

Not registered by default (so other tests that walk the registry never see it); the CLI tests
call ``register_toy()`` in their subprocess. Test files import it under MODULE by file path."""

import os

import numpy as np

from motion_index.indexers.base import Match, Technique
from motion_index.indexers.registry import register

MODULE = "motion_index_test_toy"


class ToyMean(Technique):
    """features: ``mean`` (J, 3) mean joint position relative to the root (times ``scale``) and
    ``height`` (F,) root height per row. score: RMS distance of the mean poses."""

    name = "toy_mean"
    title = "Toy mean pose"
    defaults = {"scale": 1.0, "threshold": 0.02}

    def features(self, data):
        rel = data.positions - data.positions[:, :1]
        return {"mean": rel.mean(axis=0) * self.params["scale"], "height": data.positions[:, 0, 2].copy()}

    def search(self, query, prepared, top=10, joints=None):
        entries = self.prepared(prepared, joints).entries
        j = self.joint_indices(query.data, joints)
        q = self.features(query.data)["mean"][j]
        out = []
        for e in entries:
            score = float(np.sqrt(((e.features["mean"][j] - q) ** 2).sum(-1).mean()))
            out.append(Match(e.clip, score, score < self.params["threshold"],
                             int(e.frame_map[0]), int(e.frame_map[-1]), e.path))
        out.sort(key=lambda m: (m.score, m.clip))
        return out if top is None else out[:top]


class FailsOn(ToyMean):
    """Raises in ``features`` for clips named in ``fail`` (a technique bug on one clip)."""

    name = "toy_fails"
    defaults = {**ToyMean.defaults, "fail": ""}

    def features(self, data):
        if data.name in self.params["fail"].split(","):
            raise RuntimeError(f"cannot handle {data.name}")
        return super().features(data)


class CrashesOn(ToyMean):
    """Kills its worker process on the clips named in ``crash`` (a crashing native library)."""

    name = "toy_crash"
    defaults = {**ToyMean.defaults, "crash": ""}

    def features(self, data):
        if data.name in self.params["crash"].split(","):
            os._exit(3)
        return super().features(data)


def register_toy():
    register(ToyMean)



class Sleeps(ToyMean):
    """Takes ``sleep`` seconds per clip (a slow technique: for cancel and kill tests)."""

    name = "toy_sleeps"
    defaults = {**ToyMean.defaults, "sleep": 0.5}

    def features(self, data):
        import time
        time.sleep(self.params["sleep"])
        return super().features(data)


class NanOn(ToyMean):
    """Returns NaN features for the clips named in ``nan`` (numbers that overflowed)."""

    name = "toy_nan"
    defaults = {**ToyMean.defaults, "nan": ""}

    def features(self, data):
        feats = super().features(data)
        if data.name in self.params["nan"].split(","):
            feats["mean"] = feats["mean"] * np.nan
        return feats
