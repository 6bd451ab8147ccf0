"""Build Index without freezing Blender, and the index state shown in the panel.

A build computes the clips' features, then the per-clip values the technique's searches need
(``LibraryIndex.update(warm=True)``: dtw_3d's two-way statistics and hubness), so that no Find
Similar pays for them; a cancel during that second part keeps the index.

The library index (``indexers.library.LibraryIndex``) does the work. In a UI session it runs in a
worker thread that never touches bpy; a ``bpy.app.timers`` function drains the thread's queue on
the main thread, updating the progress bar and, at the end, the index state. ``blender -b`` and
tests take the synchronous path. Caches live under the extension's user folder when installed as
an extension, else under $MOTION_INDEX_CACHE or the user's cache folder.
"""

import os
import queue
import threading
import time

import bpy
from bpy.props import BoolProperty, IntProperty

from ..indexers.library.cache import CATALOGUE
from ..indexers.library.index import LibraryError, LibraryIndex, default_cache_dir, scan
from .state import SceneError, describe, report_error, settings_of, technique_params

_INDEXES = {}  # (library, cache dir) -> LibraryIndex opened on the main thread
_JOB = None  # the running BuildJob, if any
_LAST_END = {}  # (library, cache dir) -> (message, skipped) of the last build's end there


# ---------------------------------------------------------------- where things are

def extension_package():
    """The extension's package name when installed as an extension (``bl_ext.<repo>.<id>``)."""
    pkg = (__package__ or "").rpartition(".")[0]
    return pkg if pkg.startswith("bl_ext.") else None


def cache_base(settings=None):
    """The folder that holds one cache folder per library (None: the library index's default)."""
    if settings is not None and settings.cache_path:
        return os.path.abspath(bpy.path.abspath(settings.cache_path))
    if os.environ.get("MOTION_INDEX_CACHE"):
        return None  # default_cache_dir honours it
    pkg = extension_package()
    if pkg:
        try:
            return bpy.utils.extension_path_user(pkg, path="cache", create=True)
        except (ValueError, OSError, AttributeError) as e:
            print(f"Motion Index: no extension user folder ({e}); using the user cache folder")
    return None


def cache_dir(settings, library):
    default = default_cache_dir(library)
    base = cache_base(settings)
    return os.path.join(base, os.path.basename(default)) if base else default


def library_folder(settings):
    """The library folder as an absolute path; SceneError when unset or missing."""
    raw = settings.library_path.strip()
    if not raw:
        raise SceneError("Set the library folder first (a folder of ASF/AMC or BVH clips)")
    path = os.path.abspath(bpy.path.abspath(raw))
    if not os.path.isdir(path):
        raise SceneError(f"Library folder not found: {path}")
    return path


def mode_params(name, mode):
    """Technique parameters that select whole-clip or subsequence matching, when it has one
    (the DTW techniques' ``mode``: "subsequence" | "whole")."""
    from ..indexers import TECHNIQUES, load_all
    load_all()
    defaults = getattr(TECHNIQUES.get(name), "defaults", {})
    if defaults.get("mode") in ("subsequence", "whole"):
        return {"mode": "subsequence" if mode == "SUBSEQUENCE" else "whole"}
    return {}


def make_technique(settings, name=None):
    """The technique as the panel sets it: its parameters plus the whole/subsequence mode."""
    from ..indexers import technique
    name = name or settings.technique
    return technique(name, **{**technique_params(settings, name), **mode_params(name, settings.mode)})


def open_index(settings):
    """The main thread's LibraryIndex for the settings' library (opened once, reused)."""
    library = library_folder(settings)
    key = (library, cache_dir(settings, library))
    index = _INDEXES.get(key)
    if index is None:
        index = LibraryIndex(library, cache=key[1])
        _INDEXES[key] = index
    return index


def forget_indexes():
    """Close every main-thread index (after a build, so the next use reads the new catalogue)."""
    for index in _INDEXES.values():
        index.close()
    _INDEXES.clear()


def is_building():
    return _JOB is not None and _JOB.thread.is_alive()


def job_running():
    """True from Build Index until the build's end is applied: what the panel shows as building
    (a scene's ``is_building`` alone may be stale: saved in a file, or brought back by undo)."""
    return _JOB is not None


# ---------------------------------------------------------------- index state

def index_state(settings):
    """{clips, frames, built, changed} of the current library and technique, read from the cache
    without building anything (zeros when there is no index yet)."""
    library = library_folder(settings)
    folder = cache_dir(settings, library)
    state = {"clips": 0, "frames": 0, "built": "", "changed": 0}
    if not os.path.isfile(os.path.join(folder, CATALOGUE)):
        return state
    from ..indexers.library.cache import technique_key
    index = open_index(settings)
    tech = make_technique(settings)
    store = index.store
    rows = store.clips()
    # a technique built from others (fusion) is indexed where all of them are
    stored = [store.feature_rows(technique_key(t, index.fps)[0]) for t in tech.stored_techniques()]
    indexed = [c for c in rows if all(c in have and have[c].content == rows[c].content for have in stored)]
    state["clips"] = len(indexed)
    state["frames"] = sum(rows[c].frames for c in indexed)
    mtimes = []
    for c in indexed:
        for have in stored:
            try:
                mtimes.append(os.path.getmtime(os.path.join(store.root, have[c].file)))
            except OSError:
                pass
    if mtimes:
        state["built"] = time.strftime("%Y-%m-%d %H:%M", time.localtime(max(mtimes)))
    # clips changed since: new, modified (size or time) or removed files
    try:
        files, _ = scan(library)
    except LibraryError:
        files = []
    seen = set()
    for f in files:
        seen.add(f.clip)
        row = rows.get(f.clip)
        try:
            st, sa = os.stat(f.path), os.stat(f.asf)
        except OSError:
            continue
        if row is None or f.clip not in indexed or (row.size, row.mtime_ns, row.asf_size, row.asf_mtime_ns) != (
                st.st_size, st.st_mtime_ns, sa.st_size, sa.st_mtime_ns):
            state["changed"] += 1
    state["changed"] += sum(1 for c in rows if c not in seen)
    return state


def refresh_state(scene, settings):
    """Copy :func:`index_state` into the settings (quietly: this runs from property updates)."""
    try:
        state = index_state(settings)
    except Exception as e:  # a bad folder or cache shows as an empty state, never raises in a UI update
        state = {"clips": 0, "frames": 0, "built": "", "changed": 0}
        settings.build_status = str(e)
    else:
        settings.build_status = ""
    settings.index_clips = state["clips"]
    settings.index_frames = state["frames"]
    settings.index_built = state["built"]
    settings.index_changed = state["changed"]
    return state


# ---------------------------------------------------------------- building

def nothing_indexed(report):
    """True when a finished (not cancelled) build left no clip in the index."""
    return not report.cancelled and not report.computed and not report.reused


def _precheck(library):
    """Scan before opening the cache so an empty or broken folder leaves no cache behind."""
    files, skipped = scan(library)
    if not files and not skipped:
        raise SceneError(f"No .amc or .bvh files found under {library}")
    if not files:
        reasons = "; ".join(str(s) for s in skipped[:3])
        raise SceneError(f"No clip in {library} can be read ({len(skipped)} file(s)): {reasons}")
    return files, skipped


class BuildJob:
    """Worker thread running LibraryIndex.update; talks to the main thread only through ``queue``."""

    def __init__(self, library, cache, techniques, workers, scene_name):
        self.library, self.cache, self.techniques, self.workers = library, cache, techniques, workers
        self.scene_name = scene_name
        self.filepath = bpy.data.filepath  # another file opened since: its scenes are not the build's
        self.queue = queue.Queue()
        self.cancel = threading.Event()
        self.thread = threading.Thread(target=self.run, name="motion_index_build", daemon=True)

    def run(self):
        index = None
        try:
            # its own LibraryIndex: sqlite connections belong to the thread that opens them
            index = LibraryIndex(self.library, cache=self.cache)
            report = index.update(self.techniques, workers=self.workers, cancel=self.cancel, isolate=True, warm=True,
                                  progress=lambda done, total, clip: self.queue.put(("progress", done, total, clip)))
            self.queue.put(("done", report))
        except Exception as e:
            self.queue.put(("error", describe(e)))
        finally:
            if index is not None:
                index.close()


def _settings_of(scene_name, filepath=None):
    """The scene of the build: by its name, else (renamed since the build began) the scene whose
    settings say a build runs (one build runs at a time); none when another file was opened since
    (``filepath``: the file the build began in)."""
    scene = bpy.data.scenes.get(scene_name)
    if scene is None or not scene.motion_index.is_building:
        building = next((s for s in bpy.data.scenes if s.motion_index.is_building), None)
        scene = building or (scene if filepath is None or filepath == bpy.data.filepath else None)
    return (scene, scene.motion_index) if scene is not None else (None, None)


def _redraw():
    wm = bpy.context.window_manager
    for window in (wm.windows if wm else ()):
        for area in window.screen.areas:
            if area.type in {"VIEW_3D", "NLA_EDITOR"}:
                area.tag_redraw()


def _finish(settings, scene, message, skipped=0):
    try:
        library = library_folder(settings)
        _LAST_END[(library, cache_dir(settings, library))] = (message, skipped)
    except SceneError:
        pass
    settings.is_building = False
    settings.build_progress = 1.0
    settings.index_message = message
    settings.index_skipped = skipped
    forget_indexes()
    refresh_state(scene, settings)


def after_undo(scene):
    """After undo or redo: the index state shown is re-read from the cache, and the last build's
    line put back. Build Index is no undo step: it writes only the index on disk, and the panel's
    index state is a view of that; undoing to a step taken before a build would otherwise show
    the state from before it (no index, the old message) while the index is there."""
    for other in bpy.data.scenes:   # a build runs for one scene; an undo step may say otherwise
        mi = getattr(other, "motion_index", None)
        if mi is None:
            continue
        if _JOB is None and mi.is_building:
            mi.is_building = False
        elif _JOB is not None and other.name == _JOB.scene_name and not mi.is_building:
            mi.is_building = True
    settings = getattr(scene, "motion_index", None)
    if settings is None or not settings.library_path.strip() or _JOB is not None:
        return
    refresh_state(scene, settings)
    try:
        library = library_folder(settings)
    except SceneError:
        return
    end = _LAST_END.get((library, cache_dir(settings, library)))
    if end is not None:
        settings.index_message, settings.index_skipped = end


def _poll_job():
    """Timer on the main thread: apply what the worker reported; stop when it is done."""
    global _JOB
    job = _JOB
    if job is None:
        return None
    scene, settings = _settings_of(job.scene_name, job.filepath)
    if scene is not None:
        job.scene_name = scene.name
    wm = bpy.context.window_manager
    finished = None
    while True:
        try:
            item = job.queue.get_nowait()
        except queue.Empty:
            break
        if item[0] == "progress":
            _, done, total, clip = item
            if settings is not None:
                settings.build_progress = done / total if total else 1.0
                settings.build_status = f"{done}/{total} {clip}"
            if wm:
                wm.progress_update(int(1000 * done / max(total, 1)))
        else:
            finished = item
    if finished is None:
        _redraw()
        return 0.2
    if wm:
        wm.progress_end()
    _JOB = None
    if finished[0] == "done":
        head, skipped = finished[1].headline(), finished[1].skipped_lines()
        if nothing_indexed(finished[1]):
            head = "No clip could be indexed: " + head
        print("Motion Index: " + head + "".join("\n  " + s for s in skipped))
        if settings is not None:
            _finish(settings, scene, head, len(finished[1].skipped))
    else:
        print(f"Motion Index: build failed: {finished[1]}")
        if settings is not None:
            _finish(settings, scene, f"Build failed: {finished[1]}")
    _redraw()
    return None


class MOTIONINDEX_OT_build_index(bpy.types.Operator):
    """Index the library folder with the chosen technique (new or changed clips only) and prepare its searches"""

    bl_idname = "motion_index.build_index"
    bl_label = "Build Index"
    bl_options = {"REGISTER"}

    synchronous: BoolProperty(name="Wait", default=False,
                              description="Build in the foreground (always so in background mode)")
    workers: IntProperty(name="Workers", default=0, min=0,
                         description="Processes computing features (0: one per core)")
    threaded: BoolProperty(name="Worker thread", default=False, options={"HIDDEN", "SKIP_SAVE"},
                           description="Build in a worker thread even in background mode (scripts that "
                                       "poll with wait_for_build)")

    @classmethod
    def poll(cls, context):
        settings = settings_of(context)
        if settings is None:
            return False
        if is_building():
            cls.poll_message_set("An index is being built: wait or cancel it")
            return False
        if not settings.library_path.strip():
            cls.poll_message_set("Set the library folder first")
            return False
        return True

    def execute(self, context):
        global _JOB
        settings = context.scene.motion_index
        if is_building():
            self.report({"ERROR"}, "An index is already being built; cancel it first")
            return {"CANCELLED"}
        try:
            library = library_folder(settings)
            _precheck(library)
            techniques = [make_technique(settings)]
            cache = cache_dir(settings, library)
        except Exception as e:
            return report_error(self, e)
        workers = self.workers or None
        if self.synchronous or (bpy.app.background and not self.threaded):
            return self._run_now(context, settings, library, cache, techniques, workers)
        job = BuildJob(library, cache, techniques, workers, context.scene.name)
        _JOB = job
        settings.is_building = True
        settings.build_progress = 0.0
        settings.build_status = "starting"
        context.window_manager.progress_begin(0, 1000)
        job.thread.start()
        bpy.app.timers.register(_poll_job, first_interval=0.1, persistent=True)  # also after File > Open
        self.report({"INFO"}, f"Building the {settings.technique} index of {library} in the background")
        return {"FINISHED"}

    def _run_now(self, context, settings, library, cache, techniques, workers):
        wm = context.window_manager
        forget_indexes()
        wm.progress_begin(0, 1000)
        index = None
        try:
            index = LibraryIndex(library, cache=cache)
            report = index.update(techniques, workers=workers, warm=True,
                                  progress=lambda d, t, c: wm.progress_update(int(1000 * d / max(t, 1))))
        except Exception as e:
            return report_error(self, e, "Build failed: ")
        finally:
            wm.progress_end()
            if index is not None:
                index.close()
        head, skipped = report.headline(), report.skipped_lines()
        _finish(settings, context.scene, head, len(report.skipped))
        if nothing_indexed(report):
            self.report({"ERROR"}, "No clip could be indexed: " + "; ".join(skipped) if skipped else
                        "No clip could be indexed")
            return {"CANCELLED"}
        for line in skipped:
            self.report({"WARNING"}, line)
        self.report({"INFO"}, head)
        return {"FINISHED"}


class MOTIONINDEX_OT_cancel_build(bpy.types.Operator):
    """Stop the running index build (clips finished so far stay in the cache)"""

    bl_idname = "motion_index.cancel_build"
    bl_label = "Cancel Build"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        if not is_building():
            cls.poll_message_set("No index is being built")
            return False
        return True

    def execute(self, context):
        _JOB.cancel.set()
        self.report({"INFO"}, "Cancelling the index build after the current clip")
        return {"FINISHED"}


class MOTIONINDEX_OT_refresh_index(bpy.types.Operator):
    """Re-read the index state (indexed clips, frames, clips changed since the build)"""

    bl_idname = "motion_index.refresh_index"
    bl_label = "Refresh Index State"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return settings_of(context) is not None

    def execute(self, context):
        settings = context.scene.motion_index
        forget_indexes()
        try:
            state = index_state(settings)
        except Exception as e:
            return report_error(self, e)
        refresh_state(context.scene, settings)
        self.report({"INFO"}, f"{state['clips']} clip(s) indexed, {state['frames']} frames, "
                              f"{state['changed']} changed since")
        return {"FINISHED"}


def wait_for_build(timeout=600.0):
    """Run the timer until the background build ends (for scripts and tests); True when done."""
    end = time.monotonic() + timeout
    while _JOB is not None and time.monotonic() < end:
        if _poll_job() is None:
            break
        time.sleep(0.05)
    if _JOB is None and bpy.app.timers.is_registered(_poll_job):
        bpy.app.timers.unregister(_poll_job)
    return _JOB is None


CLASSES = (MOTIONINDEX_OT_build_index, MOTIONINDEX_OT_cancel_build, MOTIONINDEX_OT_refresh_index)


def unregister_jobs():
    """Stop a running build and its timer (on unregister)."""
    global _JOB
    if _JOB is not None:
        _JOB.cancel.set()
        _JOB.thread.join(timeout=30)
        scene, settings = _settings_of(_JOB.scene_name, _JOB.filepath)
        _JOB = None
        if settings is not None:   # its end is never applied: the panel must not show it running
            settings.is_building = False
        wm = bpy.context.window_manager
        if wm:
            wm.progress_end()
    if bpy.app.timers.is_registered(_poll_job):
        bpy.app.timers.unregister(_poll_job)
    forget_indexes()
