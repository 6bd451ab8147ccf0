"""What every technique shares: parameters, the match record and queries (the registry is registry.py)."""

from dataclasses import dataclass, asdict


from ..io_amc.errors import ParameterError
from .body_parts import resolve_joints


@dataclass
class Match:
    """One ranked result. ``start``/``end`` are 1-based inclusive frames of the clip's own file
    (None when the technique does not localise); ``score`` is a distance (lower is better)
    unless the technique documents otherwise."""

    clip: str
    score: float
    match: bool
    start: int | None = None
    end: int | None = None
    path: str = ""

    def to_dict(self):
        d = asdict(self)
        d["score"] = float(self.score)
        return d


@dataclass
class Query:
    """A query as data: :class:`MotionData` of the segment plus where it came from."""

    data: object
    clip: str = ""  # library clip id when the query is a library clip (left out of results)
    start: int | None = None
    end: int | None = None
    label: str = ""


class Technique:
    """Base class. Subclasses set ``name``, ``defaults`` (the thesis's values), ``threshold``
    (the one global match threshold), ``localises``; and implement ``features`` (per clip,
    arrays only, cached by the library index) and ``search``."""

    name = "base"
    title = ""
    defaults: dict = {}
    localises = False
    higher_is_better = False

    def __init__(self, **params):
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ParameterError(f"{self.name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                             f"known: {', '.join(sorted(self.defaults))}")
        self.params = {**self.defaults, **params}

    def stored_techniques(self):
        """The techniques whose features the library's cache holds for this one: itself, or the
        members of a technique built from others (fusion)."""
        return [self]

    def cache_key(self):
        """Parameters that change the stored features (all of them unless narrowed)."""
        return {k: self.params[k] for k in sorted(self.params)}

    def features(self, data):
        """Per-clip arrays to store: ``{name: ndarray}`` from :class:`MotionData`."""
        raise NotImplementedError

    def search(self, query, entries, top=10, joints=None):
        """Ranked :class:`Match` list for ``query`` over ``entries`` (each has ``.clip``,
        ``.path``, ``.features`` dict and ``.frame_map``), best first."""
        raise NotImplementedError

    def joint_indices(self, data, joints):
        return resolve_joints(data.joint_names, joints)
