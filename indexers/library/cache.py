"""The on-disk feature store: a sqlite catalogue plus one .npz of arrays per clip and technique.

Layout of a cache folder::

    catalogue.sqlite            clips (path, size, mtime, content hash, frames, fps),
                                features (clip, technique key, content hash, file, bytes),
                                failures (unreadable clips with file, line, reason), meta (format)
    arrays/<key>/<clip>.<content>.npz   np.savez arrays, read back with allow_pickle=False

Data only, never code: arrays are loaded with ``allow_pickle=False`` and object arrays are refused.
Every file is written to a temporary name and moved into place with ``os.replace``; catalogue
changes happen in sqlite transactions, after the array file they point to exists. A catalogue that
is not a database, fails sqlite's check or has another format version is thrown away and rebuilt.
"""

import hashlib
import json
import os
import re
import shutil
import sqlite3
import time
import zipfile
from dataclasses import dataclass

import numpy as np

from ..atomic import atomic_write

FORMAT_VERSION = 2  # 2: Auto scale and per-file frame rates (io_amc.units, io_amc.frame_rate)
CATALOGUE = "catalogue.sqlite"
ARRAYS = "arrays"
FRAME_MAP = "frame_map"
_FEATURE_PREFIX = "f__"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS clips (
    clip TEXT PRIMARY KEY, path TEXT NOT NULL, asf TEXT NOT NULL,
    size INTEGER NOT NULL, mtime_ns INTEGER NOT NULL, asf_size INTEGER NOT NULL, asf_mtime_ns INTEGER NOT NULL,
    content TEXT NOT NULL, frames INTEGER NOT NULL DEFAULT 0, fps REAL NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS features (
    clip TEXT NOT NULL, key TEXT NOT NULL, technique TEXT NOT NULL, key_json TEXT NOT NULL,
    content TEXT NOT NULL, file TEXT NOT NULL, nbytes INTEGER NOT NULL, version INTEGER NOT NULL,
    PRIMARY KEY (clip, key));
CREATE TABLE IF NOT EXISTS failures (
    path TEXT PRIMARY KEY, stat TEXT NOT NULL, line INTEGER, reason TEXT NOT NULL);
"""


class CorruptEntry(Exception):
    """A stored array file that cannot be trusted (missing, truncated, not an npz, pickled data)."""


@dataclass
class ClipRow:
    clip: str
    path: str
    asf: str
    size: int
    mtime_ns: int
    asf_size: int
    asf_mtime_ns: int
    content: str
    frames: int = 0
    fps: float = 0.0

    def stat_key(self):
        return (self.path, self.size, self.mtime_ns, self.asf, self.asf_size, self.asf_mtime_ns)


@dataclass
class FeatureRow:
    clip: str
    key: str
    technique: str
    content: str
    file: str
    nbytes: int


def canonical_json(obj):
    """Stable JSON text (sorted keys, no spaces; numpy scalars and arrays as plain numbers)."""
    def plain(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (set, frozenset)):
            return sorted(o)
        return str(o)
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=plain)


def technique_key(technique, fps):
    """(key hash, canonical JSON) of everything that changes a technique's stored features."""
    text = canonical_json({"technique": technique.name, "params": technique.cache_key(), "fps": float(fps),
                           "feature_version": getattr(technique, "version", 0), "format": FORMAT_VERSION})
    return hashlib.sha256(text.encode()).hexdigest(), text


def file_sha256(path, chunk=1 << 20):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def content_hash(amc_path, asf_path):
    """One hash for a clip: its motion file's bytes and its skeleton file's bytes."""
    return hashlib.sha256(f"{file_sha256(amc_path)}:{file_sha256(asf_path)}".encode()).hexdigest()


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:80]


def _atomic_savez(path, arrays):
    atomic_write(path, lambda f: np.savez(f, **arrays), suffix=".npz")
    return os.path.getsize(path)


def read_npz(path, nbytes=None):
    """Arrays of a stored file, refusing anything but plain numeric/bool/str arrays."""
    try:
        if nbytes is not None and os.path.getsize(path) != nbytes:
            raise CorruptEntry(f"{path}: size {os.path.getsize(path)} bytes, catalogue says {nbytes}")
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise CorruptEntry(f"{path}: not an npz archive")
            out = {}
            for key in z.files:
                arr = z[key]
                if arr.dtype.hasobject:
                    raise CorruptEntry(f"{path}: array {key} holds Python objects")
                out[key] = arr
    except CorruptEntry:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise CorruptEntry(f"{path}: {type(e).__name__}: {e}") from None
    if FRAME_MAP not in out:
        raise CorruptEntry(f"{path}: no {FRAME_MAP} array")
    return out


class FeatureStore:
    """One cache folder. Opening it checks the catalogue and starts afresh if it is unusable;
    ``reset_reason`` then says why (None when the old catalogue was kept)."""

    def __init__(self, root):
        self.root = os.path.abspath(root)
        self.db_path = os.path.join(self.root, CATALOGUE)
        self.arrays = os.path.join(self.root, ARRAYS)
        self.reset_reason = None
        self.conn = None
        os.makedirs(self.root, exist_ok=True)
        try:
            self._open()
        except sqlite3.DatabaseError as e:
            self.reset(f"catalogue unreadable ({e})")
        else:
            reason = self._check()
            if reason:
                self.reset(reason)

    # -- opening, checking, resetting -------------------------------------------------------
    def _open(self):
        self.conn = sqlite3.connect(self.db_path, timeout=30)
        self.conn.execute("PRAGMA journal_mode=DELETE")
        with self.conn:
            self.conn.executescript(_SCHEMA)
            have = self.conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()
            if have is None:
                self.conn.execute("INSERT INTO meta VALUES ('format', ?)", (str(FORMAT_VERSION),))

    def _check(self):
        try:
            ok = self.conn.execute("PRAGMA quick_check").fetchone()
            if not ok or ok[0] != "ok":
                return f"catalogue check failed ({ok[0] if ok else 'no answer'})"
            version = self.conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()[0]
        except sqlite3.DatabaseError as e:
            return f"catalogue unreadable ({e})"
        if version != str(FORMAT_VERSION):
            return f"cache format version {version}, this version uses {FORMAT_VERSION}"
        return None

    def reset(self, reason):
        """Drop the catalogue and every stored array, then start an empty catalogue."""
        self.reset_reason = reason
        if self.conn is not None:
            try:
                self.conn.close()
            except sqlite3.Error:
                pass
            self.conn = None
        for suffix in ("", "-journal", "-wal", "-shm"):
            try:
                os.unlink(self.db_path + suffix)
            except FileNotFoundError:
                pass
        shutil.rmtree(self.arrays, ignore_errors=True)
        self._open()

    def close(self):
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    # -- clips ------------------------------------------------------------------------------
    def clips(self):
        rows = self.conn.execute("SELECT clip, path, asf, size, mtime_ns, asf_size, asf_mtime_ns, content, "
                                 "frames, fps FROM clips").fetchall()
        return {r[0]: ClipRow(*r) for r in rows}

    def put_clips(self, rows):
        with self.conn:
            self.conn.executemany("INSERT OR REPLACE INTO clips VALUES (?,?,?,?,?,?,?,?,?,?)",
                                  [(r.clip, r.path, r.asf, r.size, r.mtime_ns, r.asf_size, r.asf_mtime_ns,
                                    r.content, r.frames, r.fps) for r in rows])

    def set_frames(self, clip, frames, fps):
        with self.conn:
            self.conn.execute("UPDATE clips SET frames=?, fps=? WHERE clip=?", (int(frames), float(fps), clip))

    def drop_clips(self, clips):
        """Forget clips and delete their array files."""
        clips = list(clips)
        if not clips:
            return
        files = []
        with self.conn:
            for clip in clips:
                files += [r[0] for r in self.conn.execute("SELECT file FROM features WHERE clip=?", (clip,))]
                self.conn.execute("DELETE FROM features WHERE clip=?", (clip,))
                self.conn.execute("DELETE FROM clips WHERE clip=?", (clip,))
        for f in files:
            self._unlink(f)

    # -- failures (unreadable clips, remembered by file stats so they are not re-read) -------
    def failures(self):
        return {r[0]: (r[1], r[2], r[3]) for r in
                self.conn.execute("SELECT path, stat, line, reason FROM failures")}

    def put_failure(self, path, stat, line, reason):
        with self.conn:
            self.conn.execute("INSERT OR REPLACE INTO failures VALUES (?,?,?,?)", (path, stat, line, reason))

    def drop_failures(self, paths):
        with self.conn:
            self.conn.executemany("DELETE FROM failures WHERE path=?", [(p,) for p in paths])

    # -- features ---------------------------------------------------------------------------
    def feature_rows(self, key):
        rows = self.conn.execute("SELECT clip, key, technique, content, file, nbytes FROM features "
                                 "WHERE key=? AND version=?", (key, FORMAT_VERSION)).fetchall()
        return {r[0]: FeatureRow(*r) for r in rows}

    def row_is_intact(self, row):
        """Cheap check used on every update: the file exists with the recorded size."""
        try:
            return os.path.getsize(os.path.join(self.root, row.file)) == row.nbytes
        except OSError:
            return False

    def write_features(self, clip, key, technique, key_json, content, frame_map, features):
        """Store one clip's arrays for one technique key (file first, then the catalogue row)."""
        arrays = {FRAME_MAP: np.asarray(frame_map)}
        for name, value in features.items():
            value = np.asarray(value)
            if value.dtype.hasobject:
                raise TypeError(f"{technique}: feature {name!r} of {clip} is an object array; "
                                "features must be plain numeric arrays")
            arrays[_FEATURE_PREFIX + name] = value
        rel = os.path.join(ARRAYS, key[:16], f"{_safe(clip)}.{content[:16]}.npz")
        nbytes = _atomic_savez(os.path.join(self.root, rel), arrays)
        old = self.conn.execute("SELECT file FROM features WHERE clip=? AND key=?", (clip, key)).fetchone()
        with self.conn:
            self.conn.execute("INSERT OR REPLACE INTO features VALUES (?,?,?,?,?,?,?,?)",
                              (clip, key, technique, key_json, content, rel, nbytes, FORMAT_VERSION))
        if old and old[0] != rel:
            self._unlink(old[0])
        return rel

    def forget_features(self, clip, key):
        with self.conn:
            self.conn.execute("DELETE FROM features WHERE clip=? AND key=?", (clip, key))

    def load_features(self, row):
        """(frame_map, {name: array}) of a feature row; raises CorruptEntry when untrustworthy."""
        arrays = read_npz(os.path.join(self.root, row.file), row.nbytes)
        frame_map = arrays.pop(FRAME_MAP)
        feats = {k[len(_FEATURE_PREFIX):]: v for k, v in arrays.items() if k.startswith(_FEATURE_PREFIX)}
        return frame_map, feats

    def collect_garbage(self, min_age=3600.0):
        """Delete array files no catalogue row points to (and stale temporary files)."""
        if not os.path.isdir(self.arrays):
            return 0
        known = {r[0] for r in self.conn.execute("SELECT file FROM features")}
        now, removed = time.time(), 0
        for folder, _, files in os.walk(self.arrays):
            for f in files:
                full = os.path.join(folder, f)
                rel = os.path.relpath(full, self.root)
                if f.startswith(".tmp-"):
                    try:
                        stale = now - os.path.getmtime(full) > min_age
                    except OSError:
                        continue
                    if not stale:
                        continue
                elif rel in known:
                    continue
                self._unlink(rel)
                removed += 1
        return removed

    def _unlink(self, rel):
        try:
            os.unlink(os.path.join(self.root, rel))
        except OSError:
            pass
