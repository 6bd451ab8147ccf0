"""The library index: a folder of AMC and BVH clips, their per-technique features in a cache, and search.

``LibraryIndex(folder).update([technique])`` scans the folder, recomputes features only for new or
changed clips (stat first, content hash only when the stat changed), drops removed clips, and does
the work on all cores. ``search(query, technique)`` loads :class:`Entry` objects from the cache and
hands them to the technique. Clips that cannot be read are reported (file, line, reason) and skipped:
whatever one clip does (a bad file, a FIFO, a technique failing on it), the build goes on.
"""

import hashlib
import os
import re
import sys
import time
import warnings
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import numpy as np

from ...io_amc.amc import MAX_AMC_BYTES
from ...io_amc.asf import MAX_ASF_BYTES, read_asf_memo
from ...io_amc import canonical as bvh_table
from ...io_amc.bvh import MAX_BYTES as MAX_BVH_BYTES, read_bvh
from ...io_amc.bvh_canonical import CanonicalMotion, canonical_motion
from ...io_amc.clip import load_clip
from ...io_amc.errors import AcclaimError, FileWarning, MotionIndexError, ParameterError
from ...io_amc.symlinks import own_asf
from ...io_amc.textfile import not_regular
from ...io_amc.units import auto_scale, size_warning
from ..base import Query
from ..code_version import code_version
from .cache import CacheError, ClipRow, CorruptEntry, FeatureStore, content_hash, file_sha256, technique_key
from ..entries import Entry
from .labels import LabelsError, find_labels, read_labels
from . import search_state
from ..motion_data import INDEX_FPS, MotionData, canonical_data, motion_data

# the BVH reader and canonical mapping version: part of every BVH clip's content hash, so a change
# to either recomputes BVH clips only
BVH_READER_VERSION = 2


def is_bvh(path):
    return str(path).lower().endswith(".bvh")


def bvh_version():
    return 1000 * BVH_READER_VERSION + bvh_table.VERSION


def clip_content_hash(path, asf):
    """Content hash of a clip: AMC + ASF bytes, or BVH bytes + reader and name-table versions."""
    if is_bvh(path):
        tag = f"bvh-reader-{BVH_READER_VERSION}:table-{bvh_table.VERSION}"
        return hashlib.sha256(f"{tag}:{file_sha256(path)}".encode()).hexdigest()
    return content_hash(path, asf)


def load_bvh_data(path, fps=INDEX_FPS, start=None, end=None):
    """(CanonicalMotion, MotionData) of a BVH file."""
    canon = canonical_motion(read_bvh(path))
    return canon, canonical_data(canon, fps, start, end)


def read_library_clip(f):
    """A library clip (:class:`ClipFile`) as read: an AMC :class:`Clip` with its skeleton, or a BVH
    file's :class:`CanonicalMotion`."""
    if is_bvh(f.path):
        return canonical_motion(read_bvh(f.path))
    return load_clip(f.path, f.asf, skeleton=read_asf_memo(f.asf) if f.asf else None)


def clip_frames(clip):
    """(file frame count, first file frame kept, file frames per second) of a clip read by
    :func:`read_library_clip` (a BVH file's T-pose first frame is left out)."""
    if isinstance(clip, CanonicalMotion):
        return clip.file_frames, int(clip.frame_map[0]), clip.fps
    return clip.frame_count, 1, clip.fps


def clip_motion_data(clip, fps=INDEX_FPS, start=None, end=None):
    """MotionData of file frames start..end of a clip read by :func:`read_library_clip`."""
    if isinstance(clip, CanonicalMotion):
        return canonical_data(clip, fps, start, end)
    return motion_data(clip, fps, start, end)


class LibraryError(MotionIndexError, ValueError):
    """A problem the user must fix (bad folder, unknown clip, bad frame range): one clear line."""


@dataclass
class ClipFile:
    clip: str
    path: str
    asf: str


@dataclass
class Skip:
    """A clip left out of the index and why (``line`` is 1-based or None)."""

    path: str
    line: int | None
    reason: str
    folder: bool = False  # an unreadable folder: its clips stay in the index as they were

    def __str__(self):
        return f"{self.path}{'' if self.line is None else ':' + str(self.line)}: {self.reason}"


@dataclass
class BuildReport:
    techniques: list
    clips: int = 0
    computed: list = field(default_factory=list)  # clip ids whose features were (re)computed
    reused: int = 0  # (clip, technique) pairs taken from the cache
    removed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    warnings: list = field(default_factory=list)  # skeletons read past a problem (file:line: reason)
    cancelled: bool = False
    reset_reason: str | None = None
    seconds: float = 0.0
    notes: list = field(default_factory=list)  # e.g. clip ids made path-qualified because a stem repeats
    todo: int = 0  # clips that needed computing when the build started
    warmed: int = 0  # clips whose search values were computed after the build (update(warm=True))
    warm_seconds: float = 0.0
    warm_note: str = ""  # why warming stopped early, if it did

    def headline(self):
        """One line: what the build did (the panel's message, the first line of the summary)."""
        done = (f"cancelled after computing {len(self.computed)} of {self.todo} clip(s) (the clips done so far "
                "are kept)" if self.cancelled else f"indexed {len(self.computed)} clip(s)")
        head = (f"{self.clips} clips, techniques: {', '.join(self.techniques)}: {done}, reused {self.reused} "
                f"cached (clip, technique) pair(s), removed {len(self.removed)}, skipped {len(self.skipped)}, "
                f"{self.seconds:.2f} s")
        if self.reset_reason:
            head += f"; cache rebuilt: {self.reset_reason}"
        if self.warmed:
            head += f"; search values of {self.warmed} clip(s) prepared in {self.warm_seconds:.1f} s"
        if self.warm_note:
            head += f"; {self.warm_note}"
        return head

    def skipped_lines(self):
        """One line per note (clip ids made path-qualified), per skipped clip, then one per skeleton
        warning (read past, not skipped)."""
        return ([f"note {n}" for n in self.notes] + [f"skipped {s}" for s in self.skipped]
                + [f"warning {w}" for w in self.warnings])

    def summary(self):
        return "\n".join([self.headline()] + ["  " + line for line in self.skipped_lines()])


def default_cache_dir(library):
    """$MOTION_INDEX_CACHE (or $XDG_CACHE_HOME/motion_index, ~/.cache/motion_index) / <library>-<hash>."""
    base = os.environ.get("MOTION_INDEX_CACHE")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(xdg, "motion_index")
    real = os.path.realpath(library)
    tag = hashlib.sha256(real.encode()).hexdigest()[:12]
    return os.path.join(base, f"{_slug(os.path.basename(real))}-{tag}")


def _slug(name):
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)[:40] or "library"


MOTION_SUFFIXES = (".amc", ".bvh")


def scan(library):
    """(clips, skipped) for every .amc and .bvh under ``library`` (recursive, sorted by path;
    symlinked folders followed once, never one holding the library or the link; FIFOs, devices,
    unreadable folders and those links reported in ``skipped``).
    Clip ids are file stems (``35_01``); a stem found more than once gives every file with it its
    relative path as id (``A/07/07_01``; with the extension when an .amc and a .bvh share a folder
    and stem), so an id never silently means another file. A BVH clip's ``asf`` is the BVH file
    itself (it holds its skeleton)."""
    if not os.path.isdir(library):
        raise LibraryError(f"library folder not found: {library}")
    library = os.path.abspath(library)
    skipped = []
    paths = _regular_files(_walk(library, skipped), skipped)
    clips, listings = [], {}
    for path, clip in zip(paths, clip_ids(paths, library)):
        if is_bvh(path):
            clips.append(ClipFile(clip, path, path))
            continue
        try:
            asf = own_asf(path, listings)
        except AcclaimError as e:
            skipped.append(Skip(path, e.line, e.reason))
            continue
        clips.append(ClipFile(clip, path, asf))
    return clips, skipped


def _walk(library, skipped):
    """Motion file paths under ``library``: hidden folders left out, symlinked folders followed with
    loop protection (a folder is read once, by device and inode; a link to a folder that holds the
    library or the link itself is not followed, see :func:`_holding_link`), unreadable folders reported."""
    def unreadable(e):
        skipped.append(Skip(e.filename or library, None, f"folder unreadable ({e.strerror or e}); the "
                                                         "clips indexed from it are kept as they were",
                            folder=True))

    above = _ancestors(library)   # the library and every folder holding it
    seen, paths = set(), []
    for folder, dirs, files in os.walk(library, onerror=unreadable, followlinks=True):
        try:
            st = os.stat(folder)
        except OSError:
            dirs[:] = []
            continue
        if (st.st_dev, st.st_ino) in seen:  # a symlink loop, or a second link to a folder already read
            dirs[:] = []
            continue
        seen.add((st.st_dev, st.st_ino))
        kept = []
        for d in sorted(d for d in dirs if not d.startswith(".")):
            why = _holding_link(os.path.join(folder, d), folder, above)
            if why:
                skipped.append(Skip(os.path.join(folder, d), None, why))
            else:
                kept.append(d)
        dirs[:] = kept
        paths += [os.path.join(folder, f) for f in sorted(files) if f.lower().endswith(MOTION_SUFFIXES)]
    return paths


def _ancestors(folder):
    """(device, inode) of ``folder`` and of every folder above it up to ``/``, along its path as
    given and along its path with links resolved."""
    out = set()
    for path in {os.path.abspath(folder), os.path.realpath(folder)}:
        while True:
            try:
                st = os.stat(path)
            except OSError:
                pass
            else:
                out.add((st.st_dev, st.st_ino))
            parent = os.path.dirname(path)
            if parent == path:
                break
            path = parent
    return out


def _holding_link(path, folder, above):
    """Why the folder link ``path`` (in ``folder``) is not followed, or "" (not a link, or a link to
    a folder elsewhere, e.g. a subject folder on another disk). A link to the library, to a folder
    holding it (``above``: :func:`_ancestors`) or to a folder holding the link would hold itself: it
    would walk the whole file system (``/``), or the library again, for nothing."""
    if not os.path.islink(path):
        return ""
    try:
        st = os.stat(path)
    except OSError:
        return ""   # a broken link: os.walk does not enter it
    target = os.path.realpath(path)
    if (st.st_dev, st.st_ino) in above:
        return (f"a folder link to {target}, the library or a folder holding it (the library would hold "
                "itself): not followed")
    if (st.st_dev, st.st_ino) in _ancestors(folder):
        return f"a folder link to {target}, which holds the link (it would hold itself): not followed"
    return ""


def _regular_files(paths, skipped):
    """The paths that are regular files with UTF-8 names; FIFOs, devices and sockets are reported and
    never opened, and so are names the catalogue (UTF-8 text) cannot hold."""
    out = []
    for path in paths:
        try:
            path.encode("utf-8")
        except UnicodeEncodeError:  # bytes that are not UTF-8, kept by Python as surrogates
            shown = os.fsencode(path).decode("utf-8", "backslashreplace")
            skipped.append(Skip(shown, None, "the file name is not valid UTF-8: rename the file to index it"))
            continue
        kind = not_regular(path)
        if kind:
            skipped.append(Skip(path, None, f"{kind}, not a regular file: skipped"))
        else:
            out.append(path)
    return out


def _stem(path):
    return os.path.splitext(os.path.basename(path))[0]


def _relative_id(path, library):
    return os.path.splitext(os.path.relpath(path, library))[0].replace(os.sep, "/")


def clip_ids(paths, library):
    """Each path's clip id: its stem, or its relative path when the stem is not unique."""
    counts = Counter(_stem(p) for p in paths)
    ids = [_stem(p) if counts[_stem(p)] == 1 else _relative_id(p, library) for p in paths]
    again = Counter(ids)  # 07_01.amc and 07_01.bvh in one folder: keep the extension
    return [i if again[i] == 1 else os.path.relpath(p, library).replace(os.sep, "/") for i, p in zip(ids, paths)]


def duplicate_notes(clips):
    """One line per stem used by several files (their ids are then path-qualified, with the
    extension when an .amc and a .bvh share a folder and stem)."""
    by_stem = {}
    for c in clips:
        if c.clip != _stem(c.path):
            by_stem.setdefault(_stem(c.path), []).append(c.clip)
    return [f"clip id {stem} is used by {len(ids)} files; they are indexed as {', '.join(ids)}"
            for stem, ids in sorted(by_stem.items()) if len(ids) > 1]


def _under(path, folders):
    return any(os.path.commonpath([path, f]) == f for f in folders)


def _stat(path):
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns


def _compute(clip_id, amc, asf, jobs, fps, content=None):
    """Worker: read one clip and compute the features of every (key, technique) in ``jobs``.

    Returns ("ok", clip, frames, src_fps, frame_map, {key: features}, reader warnings, refusals) or
    ("error", clip, path, line, reason, parse_error); never raises, whatever the file holds. A
    technique that refuses the clip (too short, other joints) gives a reason in ``refusals`` and
    leaves the clip to the others. ``content``: the clip's content hash when the build listed it;
    files that no longer have it (changed since: the features would be stored under the old
    content) give an error. Runs in a worker process (or inline when workers=1)."""
    result = _compute_clip(clip_id, amc, asf, jobs, fps)
    if content is not None:
        try:
            same = clip_content_hash(amc, asf) == content
        except (OSError, MotionIndexError):
            same = False
        if not same:
            return ("error", clip_id, amc, None, "the file or its skeleton changed while the library was "
                                                 "being indexed: it is read again at the next build", False)
    return result


def _compute_clip(clip_id, amc, asf, jobs, fps):
    notes = ()
    try:
        if is_bvh(amc):
            with warnings.catch_warnings():   # given back in the result: the build report lists them
                warnings.simplefilter("ignore", FileWarning)
                clip, data = load_bvh_data(amc, fps)
            notes = clip.warnings
            frames = clip.file_frames
        else:
            clip = load_clip(amc, skeleton=read_asf_memo(asf))  # each ASF parsed once per process
            frames = clip.frame_count
    except MotionIndexError as e:   # the skeleton's error names the clip too, as the listing's does
        path = e.path or amc
        reason = e.reason if os.path.abspath(path) == os.path.abspath(amc) else f"{e.reason} (the skeleton of {amc})"
        return ("error", clip_id, path, e.line, reason, True)
    except Exception as e:  # noqa: BLE001 - an unforeseen input must skip its clip, not stop the build
        return ("error", clip_id, amc, None, f"cannot be read: {type(e).__name__}: {e}", False)
    try:
        if not is_bvh(amc):
            data = motion_data(clip, fps)
        out, refused = {}, []
        for key, tech in jobs:
            try:
                feats = tech.features(data)
            except MotionIndexError as e:   # this technique cannot take the clip; the others may
                refused.append(str(e))
                continue
            if not isinstance(feats, dict):
                raise TypeError(f"{tech.name}.features returned {type(feats).__name__}, not a dict of arrays")
            bad = [name for name, v in feats.items() if not _finite(v)]
            if bad:
                return ("error", clip_id, amc, None, f"{tech.name} features {', '.join(bad)} are not finite "
                                                     "(NaN or infinite): the clip's numbers are out of range",
                        False)
            out[key] = feats
    except MotionIndexError as e:   # a technique that cannot take this clip says why
        return ("error", clip_id, amc, None, str(e), False)
    except Exception as e:  # a technique failing on one clip must not stop the build
        return ("error", clip_id, amc, None, f"features failed: {type(e).__name__}: {e}", False)
    return ("ok", clip_id, frames, clip.fps, data.frame_map, out, notes, refused)


def _finite(value):
    arr = np.asarray(value)
    return arr.dtype.kind not in "fc" or bool(np.all(np.isfinite(arr)))


def _is_cancelled(cancel):
    if cancel is None:
        return False
    if hasattr(cancel, "is_set"):
        return cancel.is_set()
    return bool(cancel())


def _pool_context():
    """fork on Linux: workers inherit the already imported package, whatever its name (motion_index
    in a venv, bl_ext.* in Blender) and any registered technique. Elsewhere spawn, with
    :func:`_worker_bootstrap` making the package importable in the fresh interpreter."""
    import multiprocessing
    if sys.platform.startswith("linux"):
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _worker_bootstrap():
    """Source run by a spawned worker before it unpickles any task: registers this package under its
    own name (``__package__``, e.g. ``bl_ext.user_default.motion_index``) as a plain package path
    without running its ``__init__`` (which may need bpy), so ``<pkg>.indexers.library.index`` imports."""
    pkg = __package__.rsplit(".", 2)[0]  # <pkg>.indexers.library -> <pkg>
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return (
        "import sys, types\n"
        f"pkg, root = {pkg!r}, {root!r}\n"
        "parts = pkg.split('.')\n"
        "for i in range(1, len(parts) + 1):\n"
        "    name = '.'.join(parts[:i])\n"
        "    if name not in sys.modules:\n"
        "        m = types.ModuleType(name)\n"
        "        m.__path__ = [root] if i == len(parts) else []\n"
        "        m.__package__ = name\n"
        "        sys.modules[name] = m\n"
        "        if i > 1:\n"
        "            setattr(sys.modules['.'.join(parts[:i - 1])], parts[i - 1], m)\n")


def _worker_guard(parent, prctl=True):
    """Source run first in every worker: end the worker when its parent process ends, by any signal
    (SIGKILL included), so no orphan stays blocked on a dead pool. Linux: prctl(PR_SET_PDEATHSIG,
    SIGKILL); everywhere: a thread that exits when the parent pid changes (the fallback, and the
    cover for a parent that died before prctl took effect). One function, so that exec'd as a
    pool initializer (no globals of its own) its names are closure cells, not lost locals."""
    return (
        f"def _motion_index_guard(parent={int(parent)}, use_prctl={bool(prctl)}):\n"
        "    import os, signal, sys, threading, time\n"
        "    if use_prctl and sys.platform.startswith('linux'):\n"
        "        try:\n"
        "            import ctypes\n"
        "            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG\n"
        "        except Exception:\n"
        "            pass\n"
        "    def watch():\n"
        "        while True:\n"
        "            if os.getppid() != parent:\n"
        "                os._exit(1)\n"
        "            time.sleep(0.25)\n"
        "    if os.getppid() != parent:\n"
        "        os._exit(1)\n"
        "    threading.Thread(target=watch, name='motion_index_parent_watch', daemon=True).start()\n"
        "_motion_index_guard()\n")


def _make_pool(workers):
    ctx = _pool_context()
    source = _worker_guard(os.getpid())
    if ctx.get_start_method() != "fork":
        source = _worker_bootstrap() + source
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=exec, initargs=(source,))


def _stored(techniques, fps):
    """The techniques whose features the cache holds (``stored_techniques``), each key once."""
    out, seen = [], set()
    for t in techniques:
        for s in t.stored_techniques():
            key = technique_key(s, fps)[0]
            if key not in seen:
                seen.add(key)
                out.append(s)
    return out


def _entries_signature(entries):
    """What makes two entries lists the same library for :meth:`LibraryIndex.prepare` (clip ids,
    files and the digests of their content, in order), or None when an entry has no digest (then
    only the same list object is)."""
    entries = list(entries)
    if any(not getattr(e, "content", "") for e in entries):
        return None
    return tuple((e.clip, e.path, e.content, len(e.frame_map)) for e in entries)


def _joined(names, lists):
    """Entries of the clips every member list has, features ``{member name: features}``."""
    by_clip = [{e.clip: e for e in entries} for entries in lists]
    out = []
    for e in lists[0]:
        if all(e.clip in d for d in by_clip):
            feats = {n: d[e.clip].features for n, d in zip(names, by_clip)}
            out.append(Entry(e.clip, e.path, feats, e.frame_map, e.frames, e.description, e.classes, e.content))
    return out


class LibraryIndex:
    """A library folder and its feature cache. ``labels`` is a labels.tsv path (default: one found
    in the library folder or its parent), used for descriptions and classes of entries."""

    def __init__(self, library, cache=None, labels=None, fps=INDEX_FPS):
        if not os.path.isdir(library):
            raise LibraryError(f"library folder not found: {library}")
        self.library = os.path.abspath(library)
        self.cache_dir = os.path.abspath(cache) if cache else default_cache_dir(self.library)
        _check_apart(self.library, self.cache_dir)
        self.fps = float(fps)
        self.labels_warning = ""
        if labels is not None:
            self.labels_path, self.labels = str(labels), read_labels(labels)
        else:  # a labels.tsv found beside the library is optional: a bad one is only a warning
            self.labels_path, self.labels = find_labels(self.library), {}
            if self.labels_path:
                try:
                    self.labels = read_labels(self.labels_path)
                except LabelsError as e:
                    self.labels_path, self.labels_warning = None, f"labels ignored: {e}"
        self._store = None
        self._clips = None  # last scan: {clip: ClipFile}
        self._prepared = {}  # technique's prepare key -> (entries list, Prepared)
        self.skipped = []
        self._skeletons = {}  # asf path -> (stat, warnings)
        self.notes = []

    @property
    def store(self):
        if self._store is not None and self._store.damaged:   # opened again: a damaged catalogue is rebuilt
            self._store.close()
            self._store = None
        if self._store is None:
            self._store = FeatureStore(self.cache_dir, library=self.library)
        return self._store

    def close(self):
        if self._store is not None:
            self._store.close()
            self._store = None

    # -- scanning and the catalogue ---------------------------------------------------------
    def clips(self, rescan=False):
        """{clip id: ClipFile} of the library (scanned once, or again with rescan=True)."""
        if self._clips is None or rescan:
            files, self.skipped = scan(self.library)
            self._clips = {c.clip: c for c in files}
            self.notes = duplicate_notes(files)
        return self._clips

    def _sync_catalogue(self, report, cancel=None):
        """Bring the clips table up to date with the folder; returns {clip: ClipRow} of readable clips.
        A cancel while hashing keeps what was hashed and drops nothing (``report.cancelled``)."""
        store = self.store
        files = self.clips(rescan=True)
        if not files and not self.skipped:
            raise LibraryError(f"no .amc or .bvh files found under {self.library}")
        known = store.clips()
        rows, changed, kept = {}, [], set()  # kept: clips that exist but cannot be read now
        for clip, f in files.items():
            if _is_cancelled(cancel):
                store.put_clips(changed)
                report.cancelled = True
                return rows
            try:
                size, mtime = _stat(f.path)
                # a BVH clip has no skeleton file: its "skeleton stat" is the reader and table version,
                # so a new version re-hashes (and recomputes) BVH clips only
                asf_size, asf_mtime = (0, bvh_version()) if is_bvh(f.path) else _stat(f.asf)
            except OSError as e:
                report.skipped.append(_unreadable(f, e))
                kept.add(clip)
                continue
            too_big = _too_big(f, size, asf_size)
            if too_big:  # refused from its size, before hashing reads it all
                report.skipped.append(too_big)
                continue
            old = known.get(clip)
            row = ClipRow(clip, f.path, f.asf, size, mtime, asf_size, asf_mtime, "")
            if old is not None and old.stat_key() == row.stat_key():
                rows[clip] = old
                continue
            try:
                row.content = clip_content_hash(f.path, f.asf)
            except (OSError, MotionIndexError) as e:
                report.skipped.append(_unreadable(f, e))
                kept.add(clip)
                continue
            if old is not None and old.content == row.content:
                row.frames, row.fps = old.frames, old.fps
            rows[clip] = row
            changed.append(row)
        # a file whose times changed but not its content (touched, copied back): its new stat
        # only saves hashing it next time, so a cache that cannot be written is still current
        touched = {r.clip for r in changed if r.clip in known and known[r.clip].content == r.content}
        store.put_clips([r for r in changed if r.clip not in touched])
        try:
            store.put_clips([r for r in changed if r.clip in touched])
        except CacheError:
            pass
        # clips that cannot be read now (or are in a folder that cannot) are not "removed": they stay
        hidden = [s.path for s in self.skipped if s.folder]
        gone = [c for c, r in known.items()
                if c not in rows and c not in kept and not (hidden and _under(r.path, hidden))]
        store.drop_clips(gone)
        report.removed = gone
        return rows

    def _skeleton_warnings(self, asfs):
        """Warnings of the library's skeletons (bones left out, no person-sized unit), every build:
        each ASF is read again only when its stat changed. An unreadable ASF is left to the clips'
        skip reports."""
        out = []
        for asf in asfs:
            try:
                stat = _stat(asf)
            except OSError:
                continue
            known = self._skeletons.get(asf)
            if known is None or known[0] != stat:
                try:
                    skeleton = read_asf_memo(asf)  # remembered for the clips' reading (and forked workers)
                except AcclaimError:
                    known = (stat, [])
                else:
                    size = size_warning(skeleton, auto_scale(skeleton)[0], "Auto")
                    known = (stat, [*skeleton.warnings, *([size] if size else [])])
                self._skeletons[asf] = known
            out += known[1]
        return out

    # -- building ---------------------------------------------------------------------------
    def update(self, techniques, workers=None, progress=None, cancel=None, isolate=False, warm=False):
        """Compute missing or stale features for ``techniques`` (Technique objects) and return a
        :class:`BuildReport`. ``progress(done, total, clip)`` is called after each clip; ``cancel``
        (a threading.Event or a callable) stops the build, keeping what is done: at once with worker
        processes (they are ended), between clips when serial. ``isolate=True`` computes in worker
        processes even for one worker or one clip, so a cancel never waits for a clip.
        ``warm=True`` then computes and stores the techniques' search values (:meth:`warm`; its
        progress is reported with the clip ``"search values"``); a cancel there keeps the index."""
        t0, started = time.perf_counter(), time.time()
        asked = techniques = list(techniques)   # as asked; stored techniques below (fusion's members)
        report = BuildReport([t.name for t in techniques])
        techniques = _stored(techniques, self.fps)
        store = self.store
        report.reset_reason, store.reset_reason = store.reset_reason, None
        rows = self._sync_catalogue(report, cancel)
        report.skipped = [*self.skipped, *report.skipped]
        report.warnings = self._skeleton_warnings(sorted({r.asf for r in rows.values() if not is_bvh(r.path)}))
        report.notes = list(self.notes)
        if report.cancelled:
            report.clips = len(rows)
            report.seconds = time.perf_counter() - t0
            return report
        report.clips = len(rows)
        keys = [(technique_key(t, self.fps), t) for t in techniques]

        failures = store.failures()
        failure_stats, unreadable = {}, set()
        todo = {}  # clip -> [(key, technique)]
        for (key, key_json), tech in keys:
            have = store.feature_rows(key)
            for clip, row in rows.items():
                got = have.get(clip)
                if got is not None and got.content == row.content and store.row_is_intact(got):
                    report.reused += 1
                    continue
                todo.setdefault(clip, []).append((key, tech))
        # clips known to be unreadable with unchanged files are reported, not read again
        for clip in list(todo):
            row = rows[clip]
            stat = repr((row.stat_key(), code_version()))   # a new reader reads it again
            failure_stats[row.path] = stat
            old = failures.get(row.path)
            if old is not None and old[0] == stat:
                report.skipped.append(Skip(old[3], old[1], old[2]))
                unreadable.add(clip)
                del todo[clip]
        store.drop_failures([p for p in failures if p not in failure_stats and
                             p not in {r.path for r in rows.values()}])

        key_json = {key: text for (key, text), _ in keys}
        stored_notes = store.notes()   # warnings of reading the clips this build reuses
        for clip, (content, notes) in sorted(stored_notes.items()):
            if clip in rows and clip not in todo and clip not in unreadable and content == rows[clip].content:
                report.warnings += [n for n in notes if n not in report.warnings]
        tasks = [(clip, rows[clip].path, rows[clip].asf, jobs, self.fps, rows[clip].content)
                 for clip, jobs in todo.items()]
        report.todo = len(tasks)
        done = 0

        def finish(result):
            nonlocal done
            done += 1
            if result[0] == "ok":
                result = _store_result(store, keys, key_json, rows, result)
            if result[0] == "ok":
                _, clip, frames, src_fps, frame_map, out, notes, refused = result
                if refused:   # by those techniques only: one line for the clip
                    report.skipped.append(Skip(rows[clip].path, None, "; ".join(refused)))
                report.warnings += [n for n in notes if n not in report.warnings]
                if notes or clip in stored_notes:
                    store.set_notes(clip, rows[clip].content, notes)
                if rows[clip].frames != frames or rows[clip].fps != src_fps:
                    store.set_frames(clip, frames, src_fps)
                    rows[clip].frames, rows[clip].fps = frames, src_fps
                if out:
                    report.computed.append(clip)
                if rows[clip].path in failures:
                    store.drop_failures([rows[clip].path])
            else:
                _, clip, path, line, reason, parse_error = result
                report.skipped.append(Skip(path, line, reason))
                unreadable.add(clip)
                if parse_error:
                    store.put_failure(rows[clip].path, failure_stats[rows[clip].path], line, reason, path)
            if progress is not None:
                progress(done, len(tasks), clip)

        workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
        if not isolate and (workers == 1 or len(tasks) <= 1):
            for task in tasks:
                if _is_cancelled(cancel):
                    report.cancelled = True
                    break
                finish(_compute(*task))
        elif tasks:
            self._run_pool(tasks, workers, finish, cancel, report)
        report.clips = len(rows) - len(unreadable)
        if not report.cancelled:
            try:
                store.drop_superseded(key_json)   # features an earlier version stored: files go below
            except CacheError:
                pass                              # a read-only cache keeps them
            store.collect_garbage(before=started)   # not what another build wrote meanwhile
            if warm and report.clips:
                self._warm_after_build(asked, report, progress, cancel)
        report.seconds = time.perf_counter() - t0
        return report

    def _warm_after_build(self, techniques, report, progress, cancel):
        """:meth:`warm` every technique into ``report`` (its figures, or why it did not finish: the
        values not computed now are computed by the searches that meet their clips)."""
        t0 = time.perf_counter()
        tell = None if progress is None else (lambda done, total: progress(done, total, "search values"))
        try:
            for tech in techniques:
                report.warmed += self.warm(tech, progress=tell, cancel=cancel)
        except MotionIndexError as e:
            report.warm_note = f"search values not prepared: {e}"
        if _is_cancelled(cancel):
            report.warm_note = "search values: cancelled (searches compute the rest as they meet the clips)"
        report.warm_seconds = time.perf_counter() - t0

    @staticmethod
    def _run_pool(tasks, workers, finish, cancel, report):
        pool = _make_pool(min(workers, len(tasks)))
        pending = {}  # future -> task
        it = iter(tasks)
        stop_now = False
        try:
            # keep a bounded number of tasks in flight so a cancel takes effect quickly
            for task in it:
                pending[pool.submit(_compute, *task)] = task
                if len(pending) >= 2 * workers:
                    break
            while pending:
                if _is_cancelled(cancel):
                    report.cancelled = stop_now = True
                    break
                finished, _ = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                for f in finished:
                    task = pending.pop(f)
                    try:
                        result = f.result()
                    except BrokenProcessPool:
                        raise
                    except Exception as e:  # noqa: BLE001 - e.g. a result that cannot be sent back
                        result = ("error", task[0], task[1], None, f"worker failed: {type(e).__name__}: {e}", False)
                    finish(result)
                    nxt = next(it, None)
                    if nxt is not None and not _is_cancelled(cancel):
                        pending[pool.submit(_compute, *nxt)] = nxt
        except BrokenProcessPool as e:
            raise LibraryError(f"a worker process died while indexing ({e}); the cache keeps the clips "
                               "finished so far") from None
        except BaseException:
            stop_now = True
            raise
        finally:
            if stop_now:  # cancelled or failing: do not wait for clips in progress
                _stop_workers(pool)
            pool.shutdown(wait=True, cancel_futures=True)

    # -- reading entries and searching ------------------------------------------------------
    def entries(self, technique, update=True, workers=None, progress=None, cancel=None):
        """Entries of every indexed clip for ``technique`` (updating the cache first unless
        update=False). Array files found corrupt are recomputed."""
        if update:
            self.update([technique], workers=workers, progress=progress, cancel=cancel)
        parts = technique.stored_techniques()
        if parts != [technique]:
            return _joined([m.name for m in parts], [self.entries(m, update=False, workers=workers) for m in parts])
        store = self.store
        key, _ = technique_key(technique, self.fps)
        for attempt in range(2):
            rows = store.clips()
            have = store.feature_rows(key)
            entries, bad = [], []   # bad: (clip, content of the row found corrupt)
            for clip in sorted(rows):
                row, got = rows[clip], have.get(clip)
                if got is None or got.content != row.content:
                    continue
                try:
                    frame_map, feats = store.load_features(got)
                except CorruptEntry:
                    bad.append((clip, got.content))
                    continue
                label = self.labels.get(clip) or self.labels.get(clip.rsplit("/", 1)[-1])
                entries.append(Entry(clip, row.path, feats, frame_map, row.frames,
                                     label.description if label else "", label.classes if label else (),
                                     row.content))
            if not bad or attempt:
                return entries
            for clip, content in bad:   # another build may have stored the clip again since
                store.forget_features(clip, key, content)
            self.update([technique], workers=workers, progress=progress, cancel=cancel)
        return entries

    def indexed_clips(self, technique):
        """The clips whose ``technique`` features are stored for their current content (those
        :meth:`entries` returns without an update), from the catalogue alone: no array is read."""
        parts = technique.stored_techniques()
        if parts != [technique]:
            return set.intersection(*(self.indexed_clips(m) for m in parts))
        rows = self.store.clips()
        have = self.store.feature_rows(technique_key(technique, self.fps)[0])
        return {c for c, row in rows.items() if c in have and have[c].content == row.content}

    def clip_path(self, clip):
        """The ClipFile of a clip id; a path-qualified id (``A/07/07_01``, with or without ``.amc``)
        names its file whatever the other files are; a stem used by several files is ambiguous."""
        files = self.clips()
        if clip in files:
            return files[clip]
        want = clip[:-4] if clip.lower().endswith(".amc") else clip
        by_path = [f for f in files.values() if _relative_id(f.path, self.library) == want]
        if len(by_path) == 1:
            return by_path[0]
        same = sorted(c for c, f in files.items() if clip in (_stem(f.path), _relative_id(f.path, self.library)))
        if same:
            raise LibraryError(f"clip id {clip} is ambiguous: {len(same)} files have it; use one of "
                               f"{', '.join(same)}")
        raise LibraryError(f"clip {clip} is not in the library {self.library}")

    def query(self, spec):
        """A :class:`Query` from a library clip id ``"35_01"`` or ``"35_01:1-240"`` (1-based
        inclusive), a path to an AMC or BVH file, a :class:`MotionData` or a :class:`Query`."""
        if isinstance(spec, Query):
            return spec
        if isinstance(spec, MotionData):
            return Query(spec, label=spec.name)
        spec = str(spec)
        if not spec.strip():
            raise ParameterError("the query is empty: give a clip id (35_01), a range (35_01:1-240) or an "
                                 ".amc path")
        motion_file = spec.lower().endswith((".amc", ".bvh"))
        if motion_file and not os.path.lexists(spec) and spec in self.clips():
            motion_file = False   # the id of an .amc beside a .bvh of its stem (amc/07_01.bvh), not a path
        if motion_file and (os.sep in spec or "/" in spec):
            if not os.path.exists(spec):
                raise LibraryError(f"{spec}: no such file")
            kind = not_regular(spec)   # a FIFO or folder was "clip ... is not in the library"
            if kind:
                raise LibraryError(f"{spec}: {kind}, not a regular file: only regular files are read")
        if motion_file and os.path.isfile(spec):
            real = os.path.realpath(spec)
            own = next((c.clip for c in self.clips().values() if os.path.realpath(c.path) == real), "")
            if is_bvh(spec):
                canon, data = load_bvh_data(spec, self.fps)
                return Query(data, clip=own, start=1, end=canon.file_frames, label=spec)
            clip = load_clip(spec, own_asf(spec))
            return Query(motion_data(clip, self.fps), clip=own, start=1, end=clip.frame_count, label=spec)
        # DOTALL: an id holding a line break is an unknown clip, not a failed match; ASCII digits only
        m = re.fullmatch(r"(.+?)(?::([0-9]+)-([0-9]+))?", spec.strip(), re.DOTALL)
        clip_id, start, end = m.group(1), m.group(2), m.group(3)
        clip = read_library_clip(self.clip_path(clip_id))
        total, first, _ = clip_frames(clip)
        start = int(start) if start else first
        end = int(end) if end else total
        if start > end:
            raise LibraryError(f"frame range {start}-{end} starts after it ends: give start-end, first frame first")
        if not 1 <= start <= end <= total:
            raise LibraryError(f"frame range {start}-{end} is outside clip {clip_id} (1-{total})")
        return Query(clip_motion_data(clip, self.fps, start, end), clip=clip_id, start=start, end=end, label=spec)

    def motion(self, entry, start, end, fps=None):
        """:class:`MotionData` of frames ``start``..``end`` (1-based, of the file) of a library
        clip, read with the library's own skeleton for it: the motion source techniques get
        through :meth:`prepare` (fusion's feedback seeds)."""
        return clip_motion_data(read_library_clip(self.clip_path(entry.clip)), fps or self.fps, start, end)

    def prepare(self, technique, entries, joints=None):
        """``technique.prepare`` of ``entries`` with this library's motion source, kept while the
        same entries list is searched with the same technique settings and joints."""
        key = technique.prepare_key(joints)
        same = _entries_signature(entries)
        hit = self._prepared.get(key)
        if hit is not None and (hit[0] is entries or (same is not None and hit[2] == same)):
            return hit[1]
        prepared = technique.prepare(entries, joints, motion=self.motion)
        if self._store is not None:  # the cache folder is this program's: values kept there are read
            search_state.load(self.cache_dir, technique, prepared)
        self._prepared = {k: v for k, v in self._prepared.items()
                          if v[0] is entries or (same is not None and v[2] == same)}
        self._prepared[key] = (entries, prepared, same)
        return prepared

    def warm(self, technique, joints=None, progress=None, cancel=None):
        """Compute and store now what searches compute per clip the first time they meet it
        (dtw_3d's two-way statistics and hubness, :mod:`search_state`), so that no later search,
        in this session or another, pays for it; returns the number of clips computed (0 for a
        technique without such values). ``progress(done, total)`` reports batches of clips;
        ``cancel`` (as for :meth:`update`) stops between batches, and what is done is stored."""
        if not hasattr(technique, "warm"):
            return 0
        entries = self.entries(technique, update=False)
        if not entries:
            return 0
        prepared = self.prepare(technique, entries, joints)
        try:
            return technique.warm(prepared, joints, progress=progress, stop=lambda: _is_cancelled(cancel))
        finally:
            search_state.save(self.cache_dir, technique, prepared)

    def search(self, query, technique, top=10, joints=None, update=True, workers=None, entries=None):
        """Ranked matches (best first) of ``query`` (see :meth:`query`) with ``technique``; ``top``
        is a whole number >= 1, or None for every match."""
        if top is not None and (isinstance(top, bool) or not isinstance(top, (int, np.integer)) or top < 1):
            raise ParameterError(f"top must be a whole number of at least 1, or None for all matches; got {top!r}")
        q = self.query(query)
        if entries is None:
            entries = self.entries(technique, update=update, workers=workers)
        # the joints the technique will search (a lower-body query: the default joints it has), so
        # that the prepared state kept for them is the one the search uses, not made again each time
        joints = technique.measured_joints(q.data, joints)
        prepared = self.prepare(technique, entries, joints)
        matches = technique.search(q, prepared, top=top, joints=joints)
        if self._store is not None:
            search_state.save(self.cache_dir, technique, prepared)
        matches = [m for m in matches if np.isfinite(m.score)]  # features are checked finite at build time
        paths = {e.clip: e.path for e in entries}
        for m in matches:
            if not m.path:
                m.path = paths.get(m.clip, "")
        return matches


def _check_apart(library, cache):
    """Refuse a cache folder inside the library (its files would sit among the user's) and a library
    inside the cache folder (the cache's clean-up would run over the user's files)."""
    lib, cache_real = os.path.realpath(library), os.path.realpath(cache)
    if os.path.commonpath([lib, cache_real]) == lib:
        raise LibraryError(f"the cache folder {cache} is inside the library {library}; choose a cache folder "
                           "outside it (or leave it unset)")
    if os.path.commonpath([lib, cache_real]) == cache_real:
        raise LibraryError(f"the library {library} is inside the cache folder {cache}; choose a cache folder "
                           "outside it (or leave it unset)")


def _unreadable(f, e):
    """The Skip of a clip whose motion or skeleton file cannot be read, naming the file that failed."""
    if isinstance(e, MotionIndexError):
        path, line, reason = e.path or f.path, e.line, e.reason
    else:
        path, line, reason = e.filename or f.path, None, f"cannot read: {e.strerror or e}"
    if os.path.abspath(path) != os.path.abspath(f.path):
        reason += f" (the skeleton of {f.path})"
    return Skip(path, line, reason)


def _too_big(f, size, asf_size):
    """A Skip when the motion or skeleton file is over the size its reader accepts, else None."""
    files = ((f.path, size, MAX_BVH_BYTES, "a BVH file"),) if is_bvh(f.path) else (
        (f.path, size, MAX_AMC_BYTES, "an AMC file"), (f.asf, asf_size, MAX_ASF_BYTES, "an ASF file"))
    for path, n, limit, what in files:
        if n > limit:
            return Skip(path, None, f"file is {n / 2**20:.0f} MB, more than the {limit / 2**20:.0f} MB {what} may have")
    return None


def _store_result(store, keys, key_json, rows, result):
    """Write a computed clip's features; a clip whose features cannot be stored (not storage
    trouble, which stops the build) becomes an error result."""
    clip, frame_map, out = result[1], result[4], result[5]
    try:
        for key, feats in out.items():
            tech = next(t for (k, _), t in keys if k == key)
            store.write_features(clip, key, tech.name, key_json[key], rows[clip].content, frame_map, feats)
    except CacheError:
        raise
    except Exception as e:  # noqa: BLE001 - e.g. a technique returning object arrays
        return ("error", clip, rows[clip].path, None, f"features cannot be stored: {type(e).__name__}: {e}", False)
    return result


def _stop_workers(pool):
    """End a pool's worker processes at once (a cancel must not wait for clips in progress)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        try:
            proc.kill()
        except (OSError, AttributeError):
            pass
