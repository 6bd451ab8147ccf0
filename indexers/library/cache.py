"""The on-disk feature store: a sqlite catalogue plus one .npz of arrays per clip and technique.

Layout of a cache folder::

    motion_index-cache.json     the marker: this folder was made by Motion Index, for which library
    catalogue.sqlite            clips (path, size, mtime, content hash, frames, fps),
                                features (clip, technique key, content hash, file, bytes),
                                failures (unreadable clips with file, line, reason), meta (format)
    arrays/<key>/<clip>.<content>.npz   np.savez arrays, read back with allow_pickle=False

Data only, never code: arrays are loaded with ``allow_pickle=False`` and object arrays are refused.
Every file is written to a temporary name and moved into place with ``os.replace``; catalogue
changes happen in sqlite transactions, after the array file they point to exists. A catalogue that
is not a database, fails sqlite's check or has another format version is thrown away and rebuilt.

The store owns its folder and nothing else: it opens a folder only when it is new, empty, marked by
the marker file, an older cache of this program or what a writer left of a deleted one (files of its
own naming only), and it deletes only files of its own naming
(``catalogue.sqlite*``, ``arrays/<16 hex>/<name>.<16 hex>.npz`` and their temporary files). Storage
failures (read-only folder, full disk, a database locked by another process) raise
:class:`CacheError`: one line naming the folder and what to do.
"""

import errno
import hashlib
import io
import json
import os
import re
import sqlite3
import time
import zipfile
from dataclasses import dataclass

import numpy as np

from ...io_amc.errors import MotionIndexError
from ...io_amc.textfile import not_regular, open_regular
from ..atomic import atomic_create, atomic_write
from ..code_version import code_version

# 2: Auto scale and per-file frame rates (io_amc.units, io_amc.frame_rate)
# 3: failures name the file that failed (the ASF or the AMC)
FORMAT_VERSION = 3
CATALOGUE = "catalogue.sqlite"
MARKER = "motion_index-cache.json"
ARRAYS = "arrays"
BUSY_SECONDS = 30.0  # how long to wait for another process's write before saying the cache is locked
_KEY_DIR = re.compile(r"[0-9a-f]{16}")
_OWN_FILE = re.compile(r"[A-Za-z0-9_.-]+\.[0-9a-f]{16}\.npz|\.tmp-[A-Za-z0-9_]+\.npz")
_MARKER_TMP = re.compile(r"\.tmp-[A-Za-z0-9_]+\.json")   # a marker being written (atomic_write's naming)
STATE_FOLDER = "search_state"   # search values kept beside the features (search_state.py)
STATE_PREFIX = "two_way-"
_STATE_FILE = re.compile(re.escape(STATE_PREFIX) + r"[0-9a-f]+\.npz|\.tmp-[A-Za-z0-9_]+\.npz")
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
    path TEXT PRIMARY KEY, stat TEXT NOT NULL, line INTEGER, reason TEXT NOT NULL, file TEXT);
CREATE TABLE IF NOT EXISTS notes (clip TEXT PRIMARY KEY, content TEXT NOT NULL, notes TEXT NOT NULL);
"""


class CorruptEntry(Exception):
    """A stored array file that cannot be trusted (missing, truncated, not an npz, pickled data)."""


class CacheError(MotionIndexError, ValueError):
    """The cache folder cannot be used (not ours, not writable, full, locked): names it, says what to do."""


def storage_error(root, action, e):
    """A :class:`CacheError` for an OSError or sqlite error met while ``action`` (e.g. "writing")."""
    text = (e.strerror or str(e)) if isinstance(e, OSError) else str(e)
    code = getattr(e, "errno", None)
    low = text.lower()
    if code in (errno.EACCES, errno.EPERM, errno.EROFS) or "readonly" in low or "unable to open" in low:
        advice = "the folder is not writable: make it writable or choose another cache folder"
    elif code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) or "full" in low:
        advice = "the disk is full: free some space or choose another cache folder"
    elif "locked" in low or "busy" in low:
        advice = ("another process is writing this cache: wait for it to finish or choose another "
                  "cache folder")
    elif code in (errno.EEXIST, errno.ENOTDIR):
        advice = "that path is not a folder: choose another cache folder"
    else:
        advice = "choose another cache folder"
    return CacheError(f"{action} failed ({text}); {advice}", root)


class _Guard:
    """``with self._guard("writing"):`` turns storage failures into one CacheError line."""

    def __init__(self, root, action, store=None):
        self.root, self.action, self.store = root, action, store

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is not None and issubclass(kind, (OSError, sqlite3.OperationalError)):
            if self.store is not None and self.store.opened and self.store.removed():
                # sqlite calls a catalogue deleted under it "a readonly database": the folder is writable
                self.store.damaged = True
                raise CacheError(f"{self.action} failed: the cache folder was removed or emptied while in use; "
                                 "build the index again to make it afresh", self.root) from None
            raise storage_error(self.root, self.action, value) from None
        if kind is not None and issubclass(kind, sqlite3.DatabaseError):   # damaged since it was opened
            if self.store is not None:
                self.store.damaged = True
            raise CacheError(f"{self.action} failed ({value}): the catalogue was damaged while in use; it is "
                             "made again at the next Build Index or search", self.root) from None
        return False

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
    """(key hash, canonical JSON) of everything that changes a technique's stored features: its
    name and parameters, the rate, the store format and the code (:func:`code_version`)."""
    text = canonical_json({"technique": technique.name, "params": technique.cache_key(), "fps": float(fps),
                           "feature_version": getattr(technique, "version", 0), "format": FORMAT_VERSION,
                           "code": code_version()})
    return hashlib.sha256(text.encode()).hexdigest(), text


def file_sha256(path, chunk=1 << 20):
    """Hash of a regular file's bytes (a FIFO or device raises AcclaimError instead of blocking)."""
    h = hashlib.sha256()
    f, _ = open_regular(path)
    with f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def content_hash(amc_path, asf_path):
    """One hash for a clip: its motion file's bytes and its skeleton file's bytes."""
    return hashlib.sha256(f"{file_sha256(amc_path)}:{file_sha256(asf_path)}".encode()).hexdigest()


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:80]


def array_name(clip, key, content):
    """Where the store keeps the arrays of ``clip`` for technique ``key`` at ``content`` (relative
    to the cache folder): the only name a catalogue row may give them."""
    return os.path.join(ARRAYS, key[:16], f"{_safe(clip)}.{_safe(content[:16])}.npz")


def _atomic_savez(path, arrays):
    """Write the archive in memory first: a failing disk then fails one plain write (np.savez
    straight to a file leaves a half-closed ZipFile that complains again when collected)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    atomic_write(path, lambda f: f.write(data), suffix=".npz")
    return len(data)


def read_npz(path, nbytes=None, required=(FRAME_MAP,)):
    """Arrays of a stored file, refusing anything but plain numeric/bool/str arrays and files
    without the ``required`` arrays."""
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
    for key in required:
        if key not in out:
            raise CorruptEntry(f"{path}: no {key} array")
    return out


class FeatureStore:
    """One cache folder. Opening it checks the catalogue and starts afresh if it is unusable;
    ``reset_reason`` then says why (None when the old catalogue was kept)."""

    def __init__(self, root, library=None):
        self.root = os.path.abspath(root)
        self.db_path = os.path.join(self.root, CATALOGUE)
        self.arrays = os.path.join(self.root, ARRAYS)
        self.reset_reason = None
        self.conn = None
        self._claim(library)
        with self._guard("opening the catalogue"):
            try:
                self._open()
            except sqlite3.OperationalError:
                raise  # locked, read-only, full: the catalogue may be fine, never throw it away
            except sqlite3.DatabaseError as e:
                self.reset(f"catalogue unreadable ({e})")
            else:
                reason = self._check()
                if reason:
                    self.reset(reason)
        self.opened = True

    damaged = False   # a catalogue found damaged while open: LibraryIndex opens (and rebuilds) it again
    opened = False    # set once the folder is claimed and the catalogue open

    def removed(self):
        """Whether the folder's catalogue or marker has gone since it was opened (deleted by hand)."""
        return not (os.path.isfile(self.db_path) and os.path.isfile(os.path.join(self.root, MARKER)))

    def _guard(self, action):
        return _Guard(self.root, action, self)

    # -- owning the folder ------------------------------------------------------------------
    def _claim(self, library):
        """Make sure the folder is this program's (creating it and its marker when new) and, when
        ``library`` is given, that it holds that library's index and no other's."""
        library = os.path.realpath(library) if library is not None else None
        marker = os.path.join(self.root, MARKER)
        with self._guard("creating the cache folder"):
            os.makedirs(self.root, exist_ok=True)
            # a marker another process is writing this moment (two builds starting on a new folder)
            # does not make the folder someone else's
            names = {n for n in os.listdir(self.root) if not _MARKER_TMP.fullmatch(n)}
        for name in sorted(names & {CATALOGUE, CATALOGUE + "-journal"}):
            kind = not_regular(os.path.join(self.root, name))
            if kind:  # sqlite would block on a FIFO for good
                raise CacheError(f"{name} is {kind}, not a regular file; remove it or choose another cache "
                                 "folder", self.root)
        if MARKER in names:
            if self._owned_by_another(marker, library):
                return
        elif names and not self._is_old_cache(names) and not self._only_leftovers(names):
            raise CacheError("the folder is not empty and was not made by Motion Index; its files are left "
                             "alone: choose an empty or new cache folder", self.root)
        with self._guard("writing the cache marker"):
            text = json.dumps({"motion_index_cache": FORMAT_VERSION, "library": library}) + "\n"
            if MARKER in names:   # a marker without its library (an older version's): given one
                atomic_write(marker, lambda f: f.write(text.encode()), suffix=".json")
                return
            # a new folder: the marker is made only if no other process made one meanwhile (a build
            # of another library starting on the same new folder: both took it as theirs before)
            made = atomic_create(marker, lambda f: f.write(text.encode()), suffix=".json")
        if not made:
            self._owned_by_another(marker, library)

    def _owned_by_another(self, marker, library):
        """Refuse the folder when its marker names another library than ``library``; True when the
        marker needs no rewriting (it names a library, or none is asked for)."""
        owner = self._marker_library(marker)
        if library is not None and owner is not None and owner != library:
            raise CacheError(f"this cache folder holds the index of the library {owner}; give the "
                             f"library {library} its own cache folder (or leave the cache folder unset: "
                             "each library then gets its own)", self.root)
        return owner is not None or library is None

    def _marker_library(self, marker):
        try:
            f, size = open_regular(marker, CacheError)
            with f:
                info = json.loads(f.read(65536).decode("utf-8"))
        except (CacheError, ValueError, OSError, RecursionError):   # RecursionError: [[[[... nested
            raise CacheError(f"the marker file {MARKER} is unreadable; delete the folder to start afresh "
                             "or choose another cache folder", self.root) from None
        owner = info.get("library") if isinstance(info, dict) else None
        return owner if isinstance(owner, str) else None

    def _only_leftovers(self, names):
        """A folder holding nothing but files of this program's naming (``arrays/<16 hex>/...``,
        ``search_state/two_way-...``) in real folders: what a build or search still writing when
        its cache folder was deleted leaves, without the marker. Taken back; before, every later
        build refused it as not Motion Index's until the user deleted it."""
        if not names <= {ARRAYS, STATE_FOLDER}:
            return False

        def holds_only(folder, own):
            try:
                with os.scandir(folder) as it:
                    return all(e.is_file(follow_symlinks=False) and own.fullmatch(e.name) for e in it)
            except OSError:
                return False

        for name in names:
            folder = os.path.join(self.root, name)
            if os.path.islink(folder) or not os.path.isdir(folder):
                return False
            if name == STATE_FOLDER:
                if not holds_only(folder, _STATE_FILE):
                    return False
                continue
            try:
                keys = os.listdir(folder)
            except OSError:
                return False
            for key in keys:
                sub = os.path.join(folder, key)
                if not _KEY_DIR.fullmatch(key) or os.path.islink(sub) or not holds_only(sub, _OWN_FILE):
                    return False
        return True

    def _is_old_cache(self, names):
        """A folder made by an older version (catalogue and arrays only, the catalogue ours)."""
        if CATALOGUE not in names or not names <= {CATALOGUE, CATALOGUE + "-journal", ARRAYS}:
            return False
        try:
            conn = sqlite3.connect(f"file:{self.db_path}?mode=ro", uri=True, timeout=BUSY_SECONDS)
            try:
                return conn.execute("SELECT value FROM meta WHERE key='format'").fetchone() is not None
            finally:
                conn.close()
        except sqlite3.Error:
            return False

    # -- opening, checking, resetting -------------------------------------------------------
    def _open(self):
        self.conn = sqlite3.connect(self.db_path, timeout=BUSY_SECONDS)
        self.conn.execute("PRAGMA journal_mode=DELETE")
        with self.conn:
            self.conn.executescript(_SCHEMA)
            have = self.conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()
            if have is None:   # a new catalogue (a read-only one is never written to)
                # OR IGNORE: another process opening the new catalogue at the same moment may have
                # written it since (a plain INSERT failed on its row, and the catalogue was thrown
                # away as damaged)
                self.conn.execute("INSERT OR IGNORE INTO meta VALUES ('format', ?)", (str(FORMAT_VERSION),))

    def _check(self):
        try:
            ok = self.conn.execute("PRAGMA quick_check").fetchone()
            if not ok or ok[0] != "ok":
                return f"catalogue check failed ({ok[0] if ok else 'no answer'})"
            version = self.conn.execute("SELECT value FROM meta WHERE key='format'").fetchone()[0]
        except sqlite3.OperationalError:
            raise
        except sqlite3.DatabaseError as e:
            return f"catalogue unreadable ({e})"
        if version != str(FORMAT_VERSION):
            return f"cache format version {version}, this version uses {FORMAT_VERSION}"
        return None

    def reset(self, reason):
        """Drop the catalogue and every stored array (files of this store's naming only), then start
        an empty catalogue."""
        self.reset_reason = reason
        if self.conn is not None:
            try:
                self.conn.close()
            except sqlite3.Error:
                pass
            self.conn = None
        with self._guard("resetting the catalogue"):
            for suffix in ("", "-journal", "-wal", "-shm"):
                try:
                    os.unlink(self.db_path + suffix)
                except FileNotFoundError:
                    pass
            for rel in self._own_files():
                self._unlink(rel)
            self._open()

    def close(self):
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    # -- clips ------------------------------------------------------------------------------
    def clips(self):
        with self._guard("reading the catalogue"):
            rows = self.conn.execute("SELECT clip, path, asf, size, mtime_ns, asf_size, asf_mtime_ns, content, "
                                     "frames, fps FROM clips").fetchall()
        return {r[0]: ClipRow(*r) for r in rows}

    def put_clips(self, rows):
        with self._guard("writing the catalogue"), self.conn:
            self.conn.executemany("INSERT OR REPLACE INTO clips VALUES (?,?,?,?,?,?,?,?,?,?)",
                                  [(r.clip, r.path, r.asf, r.size, r.mtime_ns, r.asf_size, r.asf_mtime_ns,
                                    r.content, r.frames, r.fps) for r in rows])

    def set_frames(self, clip, frames, fps):
        with self._guard("writing the catalogue"), self.conn:
            self.conn.execute("UPDATE clips SET frames=?, fps=? WHERE clip=?", (int(frames), float(fps), clip))

    def drop_clips(self, clips):
        """Forget clips and delete their array files."""
        clips = list(clips)
        if not clips:
            return
        files = []
        with self._guard("writing the catalogue"), self.conn:
            for clip in clips:
                files += [f for k, c, f in self.conn.execute("SELECT key, content, file FROM features WHERE clip=?",
                                                             (clip,)) if f == array_name(clip, k, c)]
                self.conn.execute("DELETE FROM features WHERE clip=?", (clip,))
                self.conn.execute("DELETE FROM clips WHERE clip=?", (clip,))
                self.conn.execute("DELETE FROM notes WHERE clip=?", (clip,))
        for f in files:
            self._unlink(f)

    # -- reader warnings (a BVH read past a problem), so a build that reuses the clip lists them too
    def notes(self):
        """{clip: (content hash, [warning lines])} of the clips whose reading warned."""
        with self._guard("reading the catalogue"):
            rows = self.conn.execute("SELECT clip, content, notes FROM notes").fetchall()
        out = {}
        for clip, content, text in rows:
            try:
                lines = json.loads(text)
            except (ValueError, TypeError, RecursionError):
                continue                       # a damaged row is only a lost warning
            if isinstance(lines, list):
                out[clip] = (content, [str(n) for n in lines])
        return out

    def set_notes(self, clip, content, notes):
        """Keep the warnings of reading ``clip`` at ``content`` (none: forget them)."""
        with self._guard("writing the catalogue"), self.conn:
            if notes:
                self.conn.execute("INSERT OR REPLACE INTO notes VALUES (?,?,?)", (clip, content, json.dumps(list(notes))))
            else:
                self.conn.execute("DELETE FROM notes WHERE clip=?", (clip,))

    # -- failures (unreadable clips, remembered by file stats so they are not re-read) -------
    def failures(self):
        """{clip path: (stat, line, reason, failing file)}; the failing file may be the clip's ASF."""
        with self._guard("reading the catalogue"):
            rows = self.conn.execute("SELECT path, stat, line, reason, file FROM failures").fetchall()
        return {r[0]: (r[1], r[2], r[3], r[4] or r[0]) for r in rows}

    def put_failure(self, path, stat, line, reason, file=None):
        with self._guard("writing the catalogue"), self.conn:
            self.conn.execute("INSERT OR REPLACE INTO failures VALUES (?,?,?,?,?)",
                              (path, stat, line, reason, file or path))

    def drop_failures(self, paths):
        with self._guard("writing the catalogue"), self.conn:
            self.conn.executemany("DELETE FROM failures WHERE path=?", [(p,) for p in paths])

    # -- features ---------------------------------------------------------------------------
    def feature_rows(self, key):
        with self._guard("reading the catalogue"):
            rows = self.conn.execute("SELECT clip, key, technique, content, file, nbytes FROM features "
                                     "WHERE key=? AND version=?", (key, FORMAT_VERSION)).fetchall()
        return {r[0]: FeatureRow(*r) for r in rows}

    def _inside(self, rel, follow=True):
        """The full path of ``rel`` when it resolves to a file of a folder of ``arrays/`` (links
        resolved: the file's own too unless ``follow`` is False, as for deleting it), else None."""
        full = os.path.join(self.root, rel)
        real = os.path.realpath(full) if follow else os.path.join(os.path.realpath(os.path.dirname(full)),
                                                                   os.path.basename(full))
        return full if os.path.dirname(os.path.dirname(real)) == os.path.realpath(self.arrays) else None

    def _row_path(self, row):
        """The array file of a feature row, or None when the row names another file than the
        store gives it (:func:`array_name`) or one through a link out of ``arrays/``: such a row
        is corrupt, and that file is never read."""
        if row.file != array_name(row.clip, row.key, row.content):
            return None
        return self._inside(row.file)

    def row_is_intact(self, row):
        """Cheap check used on every update: the row names its own file (links are left to
        :meth:`load_features`), which has the recorded size."""
        try:
            return (row.file == array_name(row.clip, row.key, row.content)
                    and os.path.getsize(os.path.join(self.root, row.file)) == row.nbytes)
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
        rel = array_name(clip, key, content)
        if not os.path.isfile(os.path.join(self.root, MARKER)):   # never remake a folder behind the user
            self.damaged = True   # opened again (and so made afresh) at the next update or search
            raise CacheError("the cache folder was removed or emptied while the index was being built; build "
                             "again to make it afresh", self.root)
        with self._guard("writing features"):
            nbytes = _atomic_savez(os.path.join(self.root, rel), arrays)
        old = self.conn.execute("SELECT file, content FROM features WHERE clip=? AND key=?", (clip, key)).fetchone()
        with self._guard("writing the catalogue"), self.conn:
            self.conn.execute("INSERT OR REPLACE INTO features VALUES (?,?,?,?,?,?,?,?)",
                              (clip, key, technique, key_json, content, rel, nbytes, FORMAT_VERSION))
        if old and old[0] != rel and old[0] == array_name(clip, key, old[1]):
            self._unlink(old[0])
        return rel

    def forget_features(self, clip, key, content=None):
        """Drop a clip's row for ``key``; with ``content``, only while the row is of that content
        (another build may have stored the clip's new content since it was read)."""
        with self._guard("writing the catalogue"), self.conn:
            if content is None:
                self.conn.execute("DELETE FROM features WHERE clip=? AND key=?", (clip, key))
            else:
                self.conn.execute("DELETE FROM features WHERE clip=? AND key=? AND content=?", (clip, key, content))

    def load_features(self, row):
        """(frame_map, {name: array}) of a feature row; raises CorruptEntry when untrustworthy."""
        full = self._row_path(row)
        if full is None:
            raise CorruptEntry(f"{row.file!r}: not the file this cache gives clip {row.clip}")
        arrays = read_npz(full, row.nbytes)
        frame_map = arrays.pop(FRAME_MAP)
        feats = {k[len(_FEATURE_PREFIX):]: v for k, v in arrays.items() if k.startswith(_FEATURE_PREFIX)}
        return frame_map, feats

    def _own_files(self):
        """Relative paths of the array files this store may have written (its naming only)."""
        try:
            keys = [d for d in os.listdir(self.arrays) if _KEY_DIR.fullmatch(d)]
        except OSError:
            return []
        out = []
        for d in sorted(keys):
            try:
                names = os.listdir(os.path.join(self.arrays, d))
            except OSError:
                continue
            out += [os.path.join(ARRAYS, d, f) for f in sorted(names) if _OWN_FILE.fullmatch(f)]
        return out

    def drop_superseded(self, key_jsons):
        """Forget the features of the techniques of ``key_jsons`` ({key: key JSON}) stored by other
        code (an earlier version: the same JSON but for ``code``), whose files collect_garbage
        then deletes; returns how many keys went. Other techniques and parameters stay."""
        def same_but_code(text):
            try:
                d = json.loads(text)
            except (ValueError, RecursionError):
                return None
            d.pop("code", None)
            return canonical_json(d)

        current = {same_but_code(t) for t in key_jsons.values()}
        rows = self.conn.execute("SELECT DISTINCT key, key_json FROM features").fetchall()
        old = [k for k, t in rows if k not in key_jsons and same_but_code(t) in current]
        if old:
            with self._guard("writing the catalogue"), self.conn:
                self.conn.executemany("DELETE FROM features WHERE key=?", [(k,) for k in old])
        return len(old)

    def collect_garbage(self, min_age=3600.0, before=None):
        """Delete array files of this store's naming that no catalogue row points to (and stale
        temporary files). Anything else under the folder is left alone. ``before`` (a time.time()
        value: the build's start): only files last written before it go, so a file another build
        on the same folder has just written, and not yet recorded, stays."""
        known = {r[0] for r in self.conn.execute("SELECT file FROM features")}
        now, removed = time.time(), 0
        for rel in self._own_files():
            full = os.path.join(self.root, rel)
            temporary = os.path.basename(rel).startswith(".tmp-")
            if not temporary and rel in known:
                continue
            try:
                written = os.path.getmtime(full)
            except OSError:
                continue
            if (now - written <= min_age) if temporary else (before is not None and written >= before):
                continue
            if self._unlink(rel):
                removed += 1
        return removed

    def _unlink(self, rel):
        """Remove one of this store's files (quietly: a read-only cache keeps its garbage); never
        one outside ``arrays/`` (a linked folder)."""
        full = self._inside(rel, follow=False)
        if full is None:
            return False
        try:
            os.unlink(full)
            return True
        except OSError:
            return False
