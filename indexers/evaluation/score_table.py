"""Score tables: every query's full ranking of the library with one technique, computed once and
reused by every fold, rule and fusion of the generalisation protocol (``folds.py``).

A table holds, for Q query segments and N library clips, the technique's score of every clip as a
*goodness* (higher is better: a distance is negated) and the technique's own match decisions.
Query segments are described by :class:`Segment` (library clip, 1-based inclusive file frames),
so a table can be cached as plain arrays (npz, ``allow_pickle=False``) and checked against the
segments and clips it was computed for.

Query sets (:func:`query_set`):

* ``tsv``: the rows of queries.tsv;
* ``clips``: every labelled clip as a whole-clip query (what a user gets from a strip);
* ``windows``: one random window of 2 to 6 s of every clip (fixed seed);
* ``seeds``: the middle ``seconds`` of every clip (fusion's feedback query for that clip).
"""

import ast
import hashlib
import json
import os
import stat
import struct
import zipfile
import zlib
from dataclasses import dataclass

import numpy as np

from ..atomic import check_writable
from ..base import Query
from ..code_version import ROOT as CODE_ROOT, source_files
from ...io_amc.errors import MotionIndexError, ParameterError

WINDOW_SECONDS = (2.0, 6.0)
WINDOW_SEED = 10


@dataclass(frozen=True)
class Segment:
    """A query: frames start..end (1-based inclusive, of the clip's file) of library clip ``clip``."""

    qid: str
    clip: str
    start: int
    end: int


def query_set(name, frames, fps=None, tsv=None, seed=WINDOW_SEED, seconds=4.0):
    """The segments of query set ``name`` over clips ``frames`` {clip: (file frame count, file
    frames per second)} in sorted clip order; ``tsv`` the QuerySpec rows for ``"tsv"``."""
    clips = sorted(frames)
    if name == "tsv":
        if tsv is None:
            raise ParameterError("query set tsv needs the queries.tsv rows")
        return [Segment(q.name, q.clip, q.start, q.end) for q in tsv]
    if name == "clips":
        return [Segment(c, c, 1, frames[c][0]) for c in clips]
    if name == "windows":
        rng = np.random.default_rng(seed)
        out = []
        for c in clips:
            n, f = frames[c]
            length = int(round(rng.uniform(*WINDOW_SECONDS) * f))
            length = min(n, max(1, length))
            a = int(rng.integers(0, n - length + 1))
            out.append(Segment(f"{c}@{a + 1}", c, a + 1, a + length))
        return out
    if name == "seeds":
        out = []
        for c in clips:
            n, f = frames[c]
            length = min(n, max(1, int(round(seconds * f))))
            a = (n - length) // 2
            out.append(Segment(f"{c}~mid", c, a + 1, a + length))
        return out
    raise ParameterError(f"unknown query set {name!r}; choose from tsv, clips, windows, seeds")


@dataclass
class ScoreTable:
    """``good[q, j]``: how well library clip ``clips[j]`` matches query ``segments[q]`` (higher is
    better; -inf for a clip the technique did not rank); ``match[q, j]`` its own decision."""

    technique: str
    clips: list
    segments: list
    good: np.ndarray
    match: np.ndarray
    seconds: float = 0.0

    def row(self, qid):
        return [s.qid for s in self.segments].index(qid)


def rank_table(tech, entries, segments, query_data, label=None, progress=None):
    """Search every segment over ``entries`` with ``top=None`` (the complete, exact ranking).
    ``query_data(segment)`` gives its MotionData; the query's own clip is ranked like any other
    (measures leave it out), as the library's search does."""
    import time
    clips = [e.clip for e in entries]
    col = {c: j for j, c in enumerate(clips)}
    good = np.full((len(segments), len(clips)), -np.inf)
    match = np.zeros((len(segments), len(clips)), bool)
    sign = 1.0 if tech.higher_is_better else -1.0
    t0 = time.perf_counter()
    prepared = tech.prepare(entries)  # once for every query (the technique contract)
    for q, s in enumerate(segments):
        got = tech.search(Query(query_data(s), clip=s.clip, start=s.start, end=s.end, label=s.qid),
                          prepared, top=None)
        for m in got:
            j = col[m.clip]
            good[q, j] = sign * float(m.score)
            match[q, j] = bool(m.match)
        if progress is not None:
            progress(q + 1, len(segments))
    return ScoreTable(label or tech.name, clips, list(segments), good, match, time.perf_counter() - t0)


def code_digest():
    """A digest of the source that computes a table's scores (the readers and the techniques:
    ``io_amc`` and ``indexers`` without ``evaluation``), so a table made by other code is not
    read back as this code's. Each module counts by its syntax tree without docstrings, so a
    change of a comment or a docstring keeps the tables."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        h = hashlib.sha256()
        for path in source_files():   # the files the feature cache's code_version covers
            h.update(os.path.relpath(path, CODE_ROOT).encode() + b"\0")
            with open(path, "rb") as f:
                h.update(_code_of(f.read()))
        _CODE_DIGEST = h.hexdigest()[:16]
    return _CODE_DIGEST


def _code_of(source):
    """What a module computes: its syntax tree without docstrings (the source itself when it
    does not parse)."""
    try:
        tree = ast.parse(source)
    except (SyntaxError, ValueError):
        return source
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


_CODE_DIGEST = None


def table_key(label, params, clips, segments):
    """A digest of what a table depends on: technique label and parameters, clips, segments and
    the code (:func:`code_digest`)."""
    blob = json.dumps([label, params, list(clips), [[s.qid, s.clip, s.start, s.end] for s in segments],
                       code_digest()], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def save_table(path, table):
    from ..atomic import atomic_write
    seg = np.array([[s.qid, s.clip, str(s.start), str(s.end)] for s in table.segments], dtype=str).reshape(-1, 4)
    arrays = dict(clips=np.array(table.clips, dtype=str), segments=seg, good=table.good,
                  match=table.match, seconds=np.array(table.seconds), technique=np.array(table.technique))
    atomic_write(path, lambda f: np.savez(f, **arrays))   # clips first: see _not_ours


# each array's dtype kind and dimensions, as save_table writes them
_ARRAYS = {"clips": ("U", 1), "segments": ("U", 2), "good": ("f", 2), "match": ("b", 2),
           "seconds": ("f", 0), "technique": ("U", 0)}
_KIND = {"U": "text", "f": "floats", "b": "booleans"}


def load_table(path):
    """The table saved at ``path``; ValueError saying what does not check out: not an npz, a
    member whose checksum fails, a missing array, an array of another type or shape (an object
    array, which allow_pickle=False refuses), arrays that do not fit one another."""
    if not os.path.isfile(path):   # a folder; a FIFO would block the read
        raise ValueError("not a file")
    try:
        with open(path, "rb") as f:
            if f.read(4) != b"PK\x03\x04":
                raise ValueError("not an npz file")
            f.seek(0)
            with np.load(f, allow_pickle=False) as z:
                bad = z.zip.testzip()   # every member's CRC: a changed byte is not read as a score
                if bad is not None:
                    raise ValueError(f"{bad} fails its checksum")
                missing = [k for k in _ARRAYS if k not in z.files]
                if missing:
                    raise ValueError(f"no {', '.join(missing)} array")
                a = {k: z[k] for k in _ARRAYS}
    except (EOFError, KeyError, NotImplementedError, MemoryError, zipfile.BadZipFile, zlib.error,
            struct.error) as e:   # cut short, a member header that lies, an unknown compression
        raise ValueError(f"not a readable npz file: {type(e).__name__}: {e}") from None
    for k, (kind, ndim) in _ARRAYS.items():
        if a[k].dtype.kind != kind or a[k].ndim != ndim:
            raise ValueError(f"array {k} holds {a[k].dtype} in {a[k].ndim} dimension(s), "
                             f"not {_KIND[kind]} in {ndim}")
    if a["segments"].shape[1] != 4:
        raise ValueError(f"segments of {a['segments'].shape[1]} columns, not 4 (id, clip, start, end)")
    try:
        segs = [Segment(str(q), str(c), int(b), int(e)) for q, c, b, e in a["segments"]]
    except ValueError:
        raise ValueError("segment frames that are not whole numbers") from None
    table = ScoreTable(str(a["technique"]), [str(c) for c in a["clips"]], segs, a["good"], a["match"],
                       float(a["seconds"]))
    shape = (len(table.segments), len(table.clips))
    if table.good.shape != shape or table.match.shape != shape:
        raise ValueError(f"scores of shape {table.good.shape} and decisions of shape "
                         f"{table.match.shape} for {shape[0]} queries and {shape[1]} clips")
    return table


class ScoreTableError(MotionIndexError):
    """A file at a score table's name that this code did not write: it is left as it is."""


def _not_ours(path):
    """Why ``path`` is not a file save_table wrote, or None when it may be: a regular file (not a
    link) that begins as np.savez writes a table, a zip whose first member is clips.npy (a table
    cut short keeps that beginning)."""
    try:
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode) or not stat.S_ISREG(st.st_mode):
            return ("a symbolic link" if stat.S_ISLNK(st.st_mode) else "a folder" if stat.S_ISDIR(st.st_mode)
                    else "not a regular file")
        with open(path, "rb") as f:
            head = f.read(39)
    except OSError as e:
        return f"unreadable: {e.strerror or e}"
    if head[:4] != b"PK\x03\x04" or head[26:28] != b"\x09\x00" or head[30:39] != b"clips.npy":
        return ""   # what does not check out says why
    return None


def table_path(cache_dir, label, params, clips, segments):
    """Where :func:`cached_table` keeps the table of ``label`` over ``clips`` and ``segments``."""
    key = table_key(label, params, list(clips), segments)
    return os.path.join(cache_dir, f"{label.replace('/', '_')}-{key}.npz")


def _kept(path, clips, segments):
    """The table at ``path`` when it is one for ``clips`` and ``segments``; None when there is none,
    or one of ours that does not check out (computed again and replaced); ScoreTableError for any
    other file (:func:`cached_table`)."""
    if not os.path.lexists(path):
        return None
    try:
        table = load_table(path)
        if table.clips != list(clips) or table.segments != list(segments):
            raise ValueError("a table of other clips or queries")
        return table
    except (OSError, ValueError) as e:
        why = _not_ours(path)
        if why is not None:
            raise ScoreTableError(f"not a score table this program wrote ({why or e}), so it is left as "
                                  "it is; remove it or choose another --tables folder", path) from None
        return None   # one of ours, damaged: computed again and replaced


def check_tables_folder(cache_dir, planned=()):
    """Refuse, before any work, a tables folder the run could not keep its tables in: a name that is
    not a folder (a file, a link to one), a folder that cannot be written (or cannot be made), or a
    file at a name of ``planned`` ((path, clips, segments) of the tables the run will write) that
    :func:`cached_table` would refuse once the tables are computed. A file in the form save_table
    writes is not read here (it is read or replaced when its table is wanted)."""
    if os.path.lexists(cache_dir) and not os.path.isdir(cache_dir):
        raise ScoreTableError("is not a folder; --tables names the folder for the score tables", cache_dir)
    check_writable(cache_dir, "the score tables", ScoreTableError, suffix=".npz")
    for path, clips, segments in planned:
        if os.path.lexists(path) and _not_ours(path) is not None:
            _kept(path, clips, segments)   # raises for a file it would refuse


def cached_table(cache_dir, label, params, entries, segments, compute):
    """The table from ``cache_dir`` when one with the same key is there, else ``compute()``
    (saved there). ``cache_dir`` None: always computed. A file of the table's name that does not
    check out (cut short, arrays of another type, shape or clips) is computed again and replaced
    when it is one that save_table wrote; any other file there is never replaced or removed: a
    ScoreTableError names it (:func:`check_tables_folder` finds such files before the run)."""
    if cache_dir is None:
        return compute()
    clips = [e.clip for e in entries]
    path = table_path(cache_dir, label, params, clips, segments)
    table = _kept(path, clips, segments)
    if table is not None:
        return table
    table = compute()
    os.makedirs(cache_dir, exist_ok=True)
    save_table(path, table)
    return table
