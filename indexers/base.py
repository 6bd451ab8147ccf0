"""What every technique shares: parameters, the match record and queries (the registry is registry.py)."""

from dataclasses import dataclass, asdict


from ..io_amc.errors import ParameterError
from . import params as checks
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


@dataclass(eq=False)
class Prepared:
    """A technique's view of a library, made once by :meth:`Technique.prepare` and given to every
    search while the entries stay the same.

    ``entries`` (the clips), ``joints`` (the body part it was made for), ``state`` (the technique's
    own query-independent structure: DTW blocks, F-segment lists, stacked PCA segments, the members'
    views), ``motion`` (``motion(entry, start, end, fps)`` -> :class:`MotionData` of frames of a
    library clip, given by the library; None where there is none) and ``key`` (technique, parameters
    and joints it fits)."""

    key: tuple
    entries: list
    joints: object = None
    state: object = None
    motion: object = None


def entries_of(source):
    """The entries of a :class:`Prepared` or of a plain list (None: none)."""
    return source.entries if isinstance(source, Prepared) else list(source or [])


class Technique:
    """Base class. Subclasses set ``name``, ``defaults`` (the thesis's values), ``threshold``
    (the one global match threshold), ``localises``; and implement ``features`` (per clip,
    arrays only, cached by the library index) and ``search``.

    The contract: ``features(data)`` per clip; ``prepare(entries, joints, motion)`` once per
    library (it calls ``build_state``); ``search(query, prepared, top, joints)`` per query, where
    ``prepared`` is what ``prepare`` returned (a plain list of entries is prepared on the spot).
    A technique keeps no per-library or per-search state on itself."""

    name = "base"
    title = ""      # the name people read (panel, report)
    summary = ""    # one line on what it compares (the panel's tooltip)
    defaults: dict = {}
    # parameter checks (params.py): {name: (low, high)} for numbers, inclusive; {name: kind} where
    # the default's type does not say what a value may be
    limits: dict = {}
    kinds: dict = {}
    localises = False
    higher_is_better = False

    def __init__(self, **params):
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ParameterError(f"{self.name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                             f"known: {', '.join(sorted(self.defaults))}")
        for k in sorted(params):  # types and ranges (params.py); NaN would rank silently wrong
            checks.check(self.name, k, params[k], self.defaults[k], self.kinds.get(k), self.limits.get(k))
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

    def require_joints(self, data, names):
        """Refuse a clip whose skeleton lacks joints of ``names`` (the CMU joints the technique
        compares), naming them: the library skips that clip with the reason, rather than one clip
        of another skeleton stopping every search of the library."""
        missing = [n for n in names if n not in data.joint_names]
        if missing:
            shown = ", ".join(missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
            raise ParameterError(f"{self.name}: the skeleton{' of ' + data.name if data.name else ''} has no "
                                 f"joint(s) {shown}; {self.name} compares the CMU body's joints "
                                 "(docs/formats.md, docs/bvh.md)")

    state_depends_on_joints = False  # whether build_state's result differs between body parts

    def prepare_key(self, joints=None):
        """What a :class:`Prepared` must match to serve a search: technique, parameters, joints."""
        part = repr(joints) if self.state_depends_on_joints else None
        return (self.name, repr(sorted(self.params.items(), key=lambda kv: kv[0])), part)

    def prepare(self, entries, joints=None, motion=None):
        """A :class:`Prepared` for searching ``entries`` (each has ``.clip``, ``.path``,
        ``.features`` and ``.frame_map``) with ``joints``."""
        entries = list(entries)
        state = self.build_state(entries, joints) if entries else None
        return Prepared(self.prepare_key(joints), entries, joints, state, motion)

    def build_state(self, entries, joints):
        """The query-independent structure searches over ``entries`` share (None: nothing)."""
        return None

    def prepared(self, source, joints=None):
        """``source`` as a :class:`Prepared` that fits this technique and ``joints``: itself when it
        does, else prepared now (from a plain list of entries, or one made for other joints)."""
        if isinstance(source, Prepared):
            if source.key == self.prepare_key(joints):
                return source
            return self.prepare(source.entries, joints, source.motion)
        return self.prepare(entries_of(source), joints)

    def search(self, query, prepared, top=10, joints=None):
        """Ranked :class:`Match` list for ``query`` over ``prepared`` (see :meth:`prepare`; a
        list of entries also works), best first; ``top=None`` ranks every clip."""
        raise NotImplementedError

    def measured_joints(self, qdata, joints):
        """The joints a search of query data ``qdata`` uses for ``joints`` (the library prepares
        its kept state for them): as given, unless a technique searches a query on the joints it
        has (dtw)."""
        return joints

    def joint_indices(self, data, joints):
        return resolve_joints(data.joint_names, joints)
