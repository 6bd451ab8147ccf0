"""The library index: a folder of AMC clips, their per-technique features in a cache, and search.

``LibraryIndex(folder).update([technique])`` scans the folder, recomputes features only for new or
changed clips (stat first, content hash only when the stat changed), drops removed clips, and does
the work on all cores. ``search(query, technique)`` loads :class:`Entry` objects from the cache and
hands them to the technique. Clips that cannot be read are reported (file, line, reason) and skipped.
"""

import hashlib
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor, FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

from ...io_amc.asf import read_asf
from ...io_amc.clip import find_asf, load_clip
from ...io_amc.errors import AcclaimError, MotionIndexError
from ...io_amc.units import auto_scale, size_warning
from ..base import Query
from .cache import ClipRow, CorruptEntry, FeatureStore, content_hash, technique_key
from ..entries import Entry
from .labels import LabelsError, find_labels, read_labels
from ..motion_data import INDEX_FPS, MotionData, motion_data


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

    def headline(self):
        """One line: what the build did (the panel's message, the first line of the summary)."""
        head = (f"{self.clips} clips, techniques: {', '.join(self.techniques)}: indexed {len(self.computed)} "
                f"clip(s), reused {self.reused} cached (clip, technique) pair(s), removed {len(self.removed)}, "
                f"skipped {len(self.skipped)}, {self.seconds:.2f} s")
        if self.cancelled:
            head += " (cancelled: the clips done so far are kept)"
        if self.reset_reason:
            head += f"; cache rebuilt: {self.reset_reason}"
        return head

    def skipped_lines(self):
        """One line per skipped clip, then one per skeleton warning (read past, not skipped)."""
        return [f"skipped {s}" for s in self.skipped] + [f"warning {w}" for w in self.warnings]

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


def scan(library):
    """(clips, skipped) for every .amc under ``library`` (recursive, sorted by path). Clip ids are
    file stems (``35_01``); a stem seen twice gets its relative path as id."""
    if not os.path.isdir(library):
        raise LibraryError(f"library folder not found: {library}")
    library = os.path.abspath(library)
    paths = []
    for folder, dirs, files in os.walk(library):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        paths += [os.path.join(folder, f) for f in sorted(files) if f.lower().endswith(".amc")]
    clips, skipped, seen, listings = [], [], set(), {}
    for path in paths:
        try:
            asf = find_asf(path, listings)
        except AcclaimError as e:
            skipped.append(Skip(path, e.line, e.reason))
            continue
        clip = os.path.splitext(os.path.basename(path))[0]
        if clip in seen:
            clip = os.path.splitext(os.path.relpath(path, library))[0].replace(os.sep, "/")
        seen.add(clip)
        clips.append(ClipFile(clip, path, asf))
    return clips, skipped


def _stat(path):
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns


def _compute(clip_id, amc, asf, jobs, fps):
    """Worker: read one clip and compute the features of every (key, technique) in ``jobs``.

    Returns ("ok", clip, frames, src_fps, frame_map, {key: features}) or ("error", clip, path, line,
    reason, parse_error). Runs in a worker process (or inline when workers=1)."""
    try:
        clip = load_clip(amc, asf)
    except AcclaimError as e:
        return ("error", clip_id, e.path, e.line, e.reason, True)
    except (OSError, ValueError) as e:
        return ("error", clip_id, amc, None, f"{type(e).__name__}: {e}", True)
    try:
        data = motion_data(clip, fps)
        out = {}
        for key, tech in jobs:
            feats = tech.features(data)
            if not isinstance(feats, dict):
                raise TypeError(f"{tech.name}.features returned {type(feats).__name__}, not a dict of arrays")
            out[key] = feats
    except Exception as e:  # a technique failing on one clip must not stop the build
        return ("error", clip_id, amc, None, f"features failed: {type(e).__name__}: {e}", False)
    return ("ok", clip_id, clip.frame_count, clip.fps, data.frame_map, out)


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


def _make_pool(workers):
    ctx = _pool_context()
    if ctx.get_start_method() == "fork":
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=exec,
                               initargs=(_worker_bootstrap(),))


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


def _joined(names, lists):
    """Entries of the clips every member list has, features ``{member name: features}``."""
    by_clip = [{e.clip: e for e in entries} for entries in lists]
    out = []
    for e in lists[0]:
        if all(e.clip in d for d in by_clip):
            feats = {n: d[e.clip].features for n, d in zip(names, by_clip)}
            out.append(Entry(e.clip, e.path, feats, e.frame_map, e.frames, e.description, e.classes))
    return out


class LibraryIndex:
    """A library folder and its feature cache. ``labels`` is a labels.tsv path (default: one found
    in the library folder or its parent), used for descriptions and classes of entries."""

    def __init__(self, library, cache=None, labels=None, fps=INDEX_FPS):
        if not os.path.isdir(library):
            raise LibraryError(f"library folder not found: {library}")
        self.library = os.path.abspath(library)
        self.cache_dir = os.path.abspath(cache) if cache else default_cache_dir(self.library)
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

    @property
    def store(self):
        if self._store is None:
            self._store = FeatureStore(self.cache_dir)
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
        return self._clips

    def _sync_catalogue(self, report):
        """Bring the clips table up to date with the folder; returns {clip: ClipRow} of readable clips."""
        store = self.store
        files = self.clips(rescan=True)
        if not files and not self.skipped:
            raise LibraryError(f"no .amc files found under {self.library}")
        known = store.clips()
        rows, changed = {}, []
        for clip, f in files.items():
            try:
                size, mtime = _stat(f.path)
                asf_size, asf_mtime = _stat(f.asf)
            except OSError as e:
                report.skipped.append(Skip(f.path, None, f"cannot read: {e.strerror or e}"))
                continue
            old = known.get(clip)
            row = ClipRow(clip, f.path, f.asf, size, mtime, asf_size, asf_mtime, "")
            if old is not None and old.stat_key() == row.stat_key():
                rows[clip] = old
                continue
            try:
                row.content = content_hash(f.path, f.asf)
            except OSError as e:
                report.skipped.append(Skip(f.path, None, f"cannot read: {e.strerror or e}"))
                continue
            if old is not None and old.content == row.content:
                row.frames, row.fps = old.frames, old.fps
            rows[clip] = row
            changed.append(row)
        store.put_clips(changed)
        gone = [c for c in known if c not in rows]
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
                    skeleton = read_asf(asf)
                except AcclaimError:
                    known = (stat, [])
                else:
                    size = size_warning(skeleton, auto_scale(skeleton)[0], "Auto")
                    known = (stat, [*skeleton.warnings, *([size] if size else [])])
                self._skeletons[asf] = known
            out += known[1]
        return out

    # -- building ---------------------------------------------------------------------------
    def update(self, techniques, workers=None, progress=None, cancel=None):
        """Compute missing or stale features for ``techniques`` (Technique objects) and return a
        :class:`BuildReport`. ``progress(done, total, clip)`` is called after each clip; ``cancel``
        (a threading.Event or a callable) stops the build between clips, keeping what is done."""
        t0 = time.perf_counter()
        techniques = list(techniques)
        report = BuildReport([t.name for t in techniques])
        techniques = _stored(techniques, self.fps)
        store = self.store
        report.reset_reason, store.reset_reason = store.reset_reason, None
        rows = self._sync_catalogue(report)
        report.skipped = [*self.skipped, *report.skipped]
        report.warnings = self._skeleton_warnings(sorted({r.asf for r in rows.values()}))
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
            stat = repr(row.stat_key())
            failure_stats[row.path] = stat
            old = failures.get(row.path)
            if old is not None and old[0] == stat:
                report.skipped.append(Skip(row.path, old[1], old[2]))
                unreadable.add(clip)
                del todo[clip]
        store.drop_failures([p for p in failures if p not in failure_stats and
                             p not in {r.path for r in rows.values()}])

        key_json = {key: text for (key, text), _ in keys}
        tasks = [(clip, rows[clip].path, rows[clip].asf, jobs, self.fps) for clip, jobs in todo.items()]
        done = 0

        def finish(result):
            nonlocal done
            done += 1
            if result[0] == "ok":
                _, clip, frames, src_fps, frame_map, out = result
                content = rows[clip].content
                for key, feats in out.items():
                    tech = next(t for (k, _), t in keys if k == key)
                    store.write_features(clip, key, tech.name, key_json[key], content, frame_map, feats)
                if rows[clip].frames != frames or rows[clip].fps != src_fps:
                    store.set_frames(clip, frames, src_fps)
                    rows[clip].frames, rows[clip].fps = frames, src_fps
                report.computed.append(clip)
                if rows[clip].path in failures:
                    store.drop_failures([rows[clip].path])
            else:
                _, clip, path, line, reason, parse_error = result
                report.skipped.append(Skip(path, line, reason))
                if parse_error:
                    unreadable.add(clip)
                    store.put_failure(rows[clip].path, failure_stats[rows[clip].path], line, reason)
            if progress is not None:
                progress(done, len(tasks), clip)

        workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
        if workers == 1 or len(tasks) <= 1:
            for task in tasks:
                if _is_cancelled(cancel):
                    report.cancelled = True
                    break
                finish(_compute(*task))
        else:
            self._run_pool(tasks, workers, finish, cancel, report)
        report.clips = len(rows) - len(unreadable)
        if not report.cancelled:
            store.collect_garbage()
        report.seconds = time.perf_counter() - t0
        return report

    @staticmethod
    def _run_pool(tasks, workers, finish, cancel, report):
        pool = _make_pool(min(workers, len(tasks)))
        pending = set()
        it = iter(tasks)
        try:
            # keep a bounded number of tasks in flight so a cancel takes effect quickly
            for task in it:
                pending.add(pool.submit(_compute, *task))
                if len(pending) >= 2 * workers:
                    break
            while pending:
                if _is_cancelled(cancel):
                    report.cancelled = True
                    for f in pending:
                        f.cancel()
                    break
                finished, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                for f in finished:
                    finish(f.result())
                    nxt = next(it, None)
                    if nxt is not None and not _is_cancelled(cancel):
                        pending.add(pool.submit(_compute, *nxt))
        except BrokenProcessPool as e:
            raise LibraryError(f"a worker process died while indexing ({e}); the cache keeps the clips "
                               "finished so far") from None
        finally:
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
            entries, bad = [], []
            for clip in sorted(rows):
                row, got = rows[clip], have.get(clip)
                if got is None or got.content != row.content:
                    continue
                try:
                    frame_map, feats = store.load_features(got)
                except CorruptEntry:
                    bad.append(clip)
                    continue
                label = self.labels.get(clip)
                entries.append(Entry(clip, row.path, feats, frame_map, row.frames,
                                     label.description if label else "", label.classes if label else ()))
            if not bad or attempt:
                return entries
            for clip in bad:
                store.forget_features(clip, key)
            self.update([technique], workers=workers, progress=progress, cancel=cancel)
        return entries

    def clip_path(self, clip):
        files = self.clips()
        if clip not in files:
            raise LibraryError(f"clip {clip} is not in the library {self.library}")
        return files[clip]

    def query(self, spec):
        """A :class:`Query` from a library clip id ``"35_01"`` or ``"35_01:1-240"`` (1-based
        inclusive), a path to an AMC file, a :class:`MotionData` or a :class:`Query`."""
        if isinstance(spec, Query):
            return spec
        if isinstance(spec, MotionData):
            return Query(spec, label=spec.name)
        spec = str(spec)
        if spec.lower().endswith(".amc") and os.path.isfile(spec):
            clip = load_clip(spec)
            real = os.path.realpath(spec)
            own = next((c.clip for c in self.clips().values() if os.path.realpath(c.path) == real), "")
            return Query(motion_data(clip, self.fps), clip=own, start=1, end=clip.frame_count, label=spec)
        m = re.fullmatch(r"(.+?)(?::(\d+)-(\d+))?", spec.strip())
        clip_id, start, end = m.group(1), m.group(2), m.group(3)
        f = self.clip_path(clip_id)
        clip = load_clip(f.path, f.asf)
        start = int(start) if start else 1
        end = int(end) if end else clip.frame_count
        if not 1 <= start <= end <= clip.frame_count:
            raise LibraryError(f"frame range {start}-{end} is outside clip {clip_id} (1-{clip.frame_count})")
        return Query(motion_data(clip, self.fps, start, end), clip=clip_id, start=start, end=end, label=spec)

    def motion(self, entry, start, end, fps=None):
        """:class:`MotionData` of frames ``start``..``end`` (1-based, of the file) of a library
        clip, read with the library's own skeleton for it: the motion source techniques get
        through :meth:`prepare` (fusion's feedback seeds)."""
        f = self.clip_path(entry.clip)
        return motion_data(load_clip(f.path, f.asf), fps or self.fps, start, end)

    def prepare(self, technique, entries, joints=None):
        """``technique.prepare`` of ``entries`` with this library's motion source, kept while the
        same entries list is searched with the same technique settings and joints."""
        key = technique.prepare_key(joints)
        hit = self._prepared.get(key)
        if hit is not None and hit[0] is entries:
            return hit[1]
        prepared = technique.prepare(entries, joints, motion=self.motion)
        self._prepared = {k: v for k, v in self._prepared.items() if v[0] is entries}
        self._prepared[key] = (entries, prepared)
        return prepared

    def search(self, query, technique, top=10, joints=None, update=True, workers=None, entries=None):
        """Ranked matches (best first) of ``query`` (see :meth:`query`) with ``technique``."""
        q = self.query(query)
        if entries is None:
            entries = self.entries(technique, update=update, workers=workers)
        matches = technique.search(q, self.prepare(technique, entries, joints), top=top, joints=joints)
        paths = {e.clip: e.path for e in entries}
        for m in matches:
            if not m.path:
                m.path = paths.get(m.clip, "")
        return matches
