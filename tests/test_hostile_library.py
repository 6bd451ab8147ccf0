"""Issue 11, the library and its cache: nothing lost, nothing hangs. User files are never deleted,
one bad clip never stops a build, storage errors are one line, workers die with their parent, clip
ids stay unambiguous, and bad arguments are refused."""

import os
import pathlib
import shutil
import signal
import sqlite3
import stat
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pytest

from motion_index.indexers.entries import entries_from_paths
from motion_index.indexers.library import cache as cache_mod
from motion_index.indexers.library.cache import MARKER, CacheError
from motion_index.indexers.library.index import LibraryError, LibraryIndex, scan
from motion_index.io_amc.errors import ParameterError

import motion_index_test_toy as toy  # noqa: E402  (loaded by conftest.py)

TESTS = pathlib.Path(__file__).resolve().parent
TOY_CLI = ("import sys; sys.path.insert(0, sys.argv.pop(1)); import toy_technique; toy_technique.register_toy(); "
           "from motion_index.cli import main; sys.exit(main(sys.argv[1:]))")
from motion_index_test_library import SMALL, make_library  # noqa: E402  (tests/library_copies.py)
ALL = sorted(sum(SMALL.values(), []))


@pytest.fixture
def lib(cmu, tmp_path):
    return make_library(cmu, tmp_path / "lib")


def cli(*args, user=None, timeout=120, preexec=None):
    """The CLI with the toy technique registered, in a fresh interpreter (optionally as ``user``)."""
    cmd = [sys.executable, "-c", TOY_CLI, str(TESTS)] + [str(a) for a in args]
    if user is not None:
        cmd = [SETPRIV, f"--reuid={user}", f"--regid={user}", "--clear-groups"] + cmd
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, preexec_fn=preexec)


def one_line_error(r, *words):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def direct(tech, library):
    return {e.clip: e for e in entries_from_paths(tech, sorted(pathlib.Path(library).rglob("*.amc")))}


def assert_stored(index, tech, want):
    """The cache holds exactly ``want`` (entries computed directly, without the library)."""
    got = {e.clip: e for e in LibraryIndex(index.library, cache=index.cache_dir).entries(tech, update=False)}
    assert sorted(got) == sorted(want)
    for clip, e in want.items():
        for k in e.features:
            assert np.array_equal(got[clip].features[k], e.features[k]), (clip, k)


# ---------------------------------------------------------------- other users (chmod means nothing to root)

OTHER = 65534 if os.geteuid() == 0 else None  # "nobody" when the tests run as root
SETPRIV = shutil.which("setpriv")


@pytest.fixture
def public(tmp_path):
    """A folder another user can read (pytest's tmp_path is private to root)."""
    if OTHER is not None and SETPRIV is None:
        pytest.skip("running as root without setpriv: cannot run the CLI as a user whom permissions stop")
    if OTHER is None:
        yield tmp_path
        return
    folder = pathlib.Path(tempfile.mkdtemp(prefix="mi11-", dir="/tmp"))
    folder.chmod(0o755)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def give_to_other(path):
    """Make ``path`` (a tree) the other user's, so it can write there."""
    if OTHER is None:
        return
    for folder, dirs, files in os.walk(path):
        os.chown(folder, OTHER, OTHER)
        for f in files:
            os.chown(os.path.join(folder, f), OTHER, OTHER)


def readable_by_all(path):
    for folder, dirs, files in os.walk(path):
        os.chmod(folder, 0o755)
        for f in files:
            os.chmod(os.path.join(folder, f), 0o644)


# ---------------------------------------------------------------- 1. user files deleted

def test_cache_folder_that_is_the_library_is_refused_and_nothing_is_deleted(lib):
    mine = lib / "arrays"
    mine.mkdir()
    (mine / "notes.txt").write_text("my own file")
    (mine / "0123456789abcdef").mkdir()
    (mine / "0123456789abcdef" / "07_09.0123456789abcdef.npz").write_bytes(b"mine too")
    before = sorted(p.relative_to(lib) for p in lib.rglob("*"))
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", lib, "--workers", "1")
    one_line_error(r, str(lib), "inside the library")
    assert sorted(p.relative_to(lib) for p in lib.rglob("*")) == before


def test_non_empty_foreign_folder_is_refused(lib, tmp_path):
    foreign = tmp_path / "stuff"
    (foreign / "arrays").mkdir(parents=True)
    (foreign / "arrays" / "photo.jpg").write_bytes(b"\xff\xd8")
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", foreign, "--workers", "1")
    one_line_error(r, str(foreign), "not made by Motion Index")
    assert sorted(p.name for p in foreign.rglob("*")) == ["arrays", "photo.jpg"]


def test_library_inside_the_cache_is_refused(lib):
    with pytest.raises(LibraryError, match="inside the cache folder"):
        LibraryIndex(lib, cache=lib.parent)


def test_garbage_collection_and_reset_delete_only_the_stores_own_files(lib, tmp_path):
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    index.update([tech], workers=1)
    arrays = tmp_path / "cache" / "arrays"
    key_dir = next(d for d in arrays.iterdir() if d.is_dir())
    planted = [arrays / "readme.txt", arrays / "mine" / "x.npz", key_dir / "keep.npz", key_dir / "07_09.npz"]
    ours = key_dir / "07_09.0123456789abcdef.npz"  # of the store's naming, listed nowhere: garbage
    for p in planted + [ours]:
        p.parent.mkdir(exist_ok=True)
        p.write_bytes(b"x")
    index.update([tech], workers=1)
    assert all(p.exists() for p in planted) and not ours.exists()
    index.store.reset("test")
    assert all(p.exists() for p in planted)
    assert not list(arrays.rglob("*.*.npz")) or all(p in planted for p in arrays.rglob("*.npz"))


def test_two_libraries_sharing_one_cache_folder_never_evict_each_other(cmu, tmp_path):
    a = make_library(cmu, tmp_path / "A", {"07": ["07_09", "07_10"]})
    b = make_library(cmu, tmp_path / "B", {"09": ["09_06"]})
    tech = toy.ToyMean()
    shared = tmp_path / "shared"
    ia = LibraryIndex(a, cache=shared)
    assert len(ia.update([tech], workers=1).computed) == 2
    ia.close()
    with pytest.raises(CacheError, match=f"holds the index of the library {a}"):
        LibraryIndex(b, cache=shared).update([tech], workers=1)
    again = LibraryIndex(a, cache=shared).update([tech], workers=1)
    assert again.reused == 2 and not again.computed and not again.removed


def test_libraries_sharing_a_cache_base_keep_their_own_folders(cmu, tmp_path, monkeypatch):
    monkeypatch.setenv("MOTION_INDEX_CACHE", str(tmp_path / "base"))
    a = make_library(cmu, tmp_path / "A" / "lib", {"07": ["07_09"]})
    b = make_library(cmu, tmp_path / "B" / "lib", {"07": ["07_09"]})  # same folder name, same clip id
    tech = toy.ToyMean()
    for lib in (a, b, a, b):
        report = LibraryIndex(lib).update([tech], workers=1)
        assert not report.removed
    assert LibraryIndex(a).update([tech], workers=1).reused == 1
    assert len(list((tmp_path / "base").iterdir())) == 2


# ---------------------------------------------------------------- 5. storage errors, umask

def test_read_only_cache_searches_and_a_changed_clip_gives_one_line(lib, public, cmu):
    library = make_library(cmu, public / "lib")
    cache = public / "cache"
    r = cli("index", "--library", library, "--technique", "toy_mean", "--cache", cache, "--workers", "1")
    assert r.returncode == 0, r.stderr
    readable_by_all(public)
    if OTHER is None:  # not root: take the write bits away instead
        for p in [cache, *cache.rglob("*")]:
            p.chmod(p.stat().st_mode & ~0o222)
    try:
        r = cli("search", "--library", library, "--technique", "toy_mean", "--cache", cache, "--query", "07_09",
                "--workers", "1", user=OTHER)
        assert r.returncode == 0 and "07_09" in r.stdout and not r.stderr, (r.stdout, r.stderr)
        # a clip touched, its content the same: the read-only cache is still current
        touched = library / "07" / "07_11.amc"
        os.utime(touched, ns=(touched.stat().st_atime_ns, touched.stat().st_mtime_ns + 10 ** 9))
        r = cli("search", "--library", library, "--technique", "toy_mean", "--cache", cache, "--query", "07_09",
                "--workers", "1", user=OTHER)
        assert r.returncode == 0 and "07_09" in r.stdout and not r.stderr, (r.stdout, r.stderr)
        amc = library / "07" / "07_10.amc"
        os.chmod(amc, 0o644)
        with open(amc, "a") as f:
            f.write("\n")
        r = cli("search", "--library", library, "--technique", "toy_mean", "--cache", cache, "--query", "07_09",
                "--workers", "1", user=OTHER)
        one_line_error(r, str(cache), "not writable")
    finally:
        for p in [cache, *cache.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)


FULL_DISK = """
set -u
mount -t tmpfs -o size=48k tmpfs "$1" || exit 99
"$2" -c "$3" "$4" index --library "$5" --technique toy_mean --cache "$1/cache" --workers 1 >"$6/out1" 2>"$6/err1"
echo $? >"$6/rc1"
mount -o remount,size=4m "$1"  # space freed
"$2" -c "$3" "$4" index --library "$5" --technique toy_mean --cache "$1/cache" --workers 1 >"$6/out2" 2>"$6/err2"
echo $? >"$6/rc2"
"$2" -c "$3" "$4" index --library "$5" --technique toy_mean --cache "$1/cache" --workers 1 >"$6/out3" 2>"$6/err3"
"""


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"),
                    reason="needs root and unshare to mount a small tmpfs (a real full disk) in a private namespace")
def test_full_disk_gives_one_line_and_the_next_run_completes(lib, tmp_path):
    disk, logs = tmp_path / "disk", tmp_path / "logs"
    disk.mkdir()
    logs.mkdir()
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", FULL_DISK, "sh", str(disk),
                        sys.executable, TOY_CLI, str(TESTS), str(lib), str(logs)], capture_output=True, text=True,
                       timeout=120)
    if r.returncode == 99:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    read = lambda name: (logs / name).read_text()  # noqa: E731
    err = read("err1").strip()
    assert read("rc1").strip() == "2" and len(err.splitlines()) == 1, (read("out1"), err)
    assert str(disk / "cache") in err and "disk is full" in err and "Traceback" not in err, err
    assert read("rc2").strip() == "0", read("err2")
    assert "reused 5 cached" in read("out3") and "indexed 0 clip(s)" in read("out3"), read("out3")


def test_locked_catalogue_is_reported_not_thrown_away(lib, tmp_path, monkeypatch):
    tech = toy.ToyMean()
    LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    monkeypatch.setattr(cache_mod, "BUSY_SECONDS", 0.2)
    holder = sqlite3.connect(tmp_path / "cache" / "catalogue.sqlite", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(CacheError, match="another process is writing this cache") as info:
            LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
        assert str(tmp_path / "cache") in str(info.value)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    again = LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    assert again.reused == len(ALL) and again.reset_reason is None


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_cache_files_follow_the_umask(lib, tmp_path, umask):
    old = os.umask(umask)
    try:
        LibraryIndex(lib, cache=tmp_path / "cache").update([toy.ToyMean()], workers=1)
    finally:
        os.umask(old)
    files = list((tmp_path / "cache" / "arrays").rglob("*.npz")) + [tmp_path / "cache" / MARKER]
    assert files
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~umask, f


# ---------------------------------------------------------------- 2. one file stops every build

def _huge_frame(lib, clip="07_10"):
    path = lib / "07" / f"{clip}.amc"
    lines = path.read_text(encoding="latin-1").splitlines()
    last = max(i for i, s in enumerate(lines) if s.strip().isdigit())
    lines[last] = "99999999999999999999999"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path, last + 1


@pytest.mark.parametrize("workers", ["1", "2"])
def test_huge_frame_number_skips_one_clip_and_indexes_the_rest(lib, tmp_path, workers):
    path, line = _huge_frame(lib)
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c", "--workers", workers)
    assert r.returncode == 0, r.stderr
    assert f"{path}:{line}: frame number" in r.stdout and "indexed 4 clip(s)" in r.stdout, r.stdout
    r = cli("search", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c", "--query", "07_09",
            "--top", "0")
    assert r.returncode == 0 and r.stdout.count("\n") == 2 + 4, (r.stdout, r.stderr)


@pytest.mark.parametrize("workers", [1, 2])
def test_any_exception_reading_a_clip_skips_only_that_clip(lib, tmp_path, monkeypatch, workers):
    from motion_index.indexers.library import index as index_mod
    real = index_mod.load_clip

    def flaky(amc, asf=None, **kw):
        if os.path.basename(amc) == "07_10.amc":
            raise OverflowError("Python int too large to convert to C long")
        return real(amc, asf, **kw)
    monkeypatch.setattr(index_mod, "load_clip", flaky)  # forked workers inherit the patch
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=workers)
    assert sorted(report.computed) == [c for c in ALL if c != "07_10"]
    (skip,) = report.skipped
    assert skip.path.endswith("07_10.amc") and "OverflowError" in skip.reason


def test_nan_features_skip_the_clip_and_no_ranking_holds_nan(lib, tmp_path):
    tech = toy.NanOn(nan="07_10")
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    (skip,) = report.skipped
    assert skip.path.endswith("07_10.amc") and "not finite" in skip.reason
    matches = index.search("07_09", tech, top=None, update=False)
    assert len(matches) == 4 and all(np.isfinite(m.score) for m in matches)


def test_asf_length_1e_320_never_reaches_a_ranking(lib, tmp_path):
    asf = lib / "09" / "09.asf"
    text = asf.read_text()
    asf.write_text(text.replace("length 0.45", "length 1e-320", 1))
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    (skip,) = report.skipped
    assert skip.path == str(asf) and skip.line == text[:text.index("length 0.45")].count("\n") + 1
    assert all(np.isfinite(m.score) for m in index.search("07_09", tech, top=None, update=False))


def test_threaded_blender_build_skips_the_bad_clip_and_names_it(lib, tmp_path):
    pytest.importorskip("bpy")
    from motion_index.operators.build_index import BuildJob
    path, line = _huge_frame(lib)
    job = BuildJob(str(lib), str(tmp_path / "cache"), [toy.ToyMean()], 2, "Scene")
    job.run()
    items = []
    while not job.queue.empty():
        items.append(job.queue.get())
    kind, report = items[-1]
    assert kind == "done", items[-1]
    assert sorted(report.computed) == [c for c in ALL if c != "07_10"]
    assert [str(s) for s in report.skipped] == [f"{path}:{line}: frame number 99999999999999999999999 is too "
                                                "large (over 1000000000)"]


# ---------------------------------------------------------------- 3. hangs and unbounded reads, cancel

def test_fifo_clip_and_fifo_skeleton_do_not_hang_the_build(lib, tmp_path):
    os.mkfifo(lib / "07" / "07_50.amc")
    os.unlink(lib / "09" / "09.asf")
    os.mkfifo(lib / "09" / "09.asf")
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c", "--workers", "1",
            timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert f"{lib / '07' / '07_50.amc'}: a FIFO (named pipe), not a regular file" in out, out
    # find_asf lists regular files only: the FIFO skeleton is not there, its clip is skipped saying so
    assert f"{lib / '09' / '09_06.amc'}: no skeleton found" in out, out
    assert "indexed 4 clip(s)" in out, out
    # and hashing (the build's first read of a changed file) refuses a FIFO instead of blocking on it
    from motion_index.indexers.library.cache import content_hash
    from motion_index.io_amc.errors import AcclaimError
    box = {}
    t = threading.Thread(target=lambda: box.update(r=pytest.raises(AcclaimError, content_hash,
                                                                    lib / "07" / "07_09.amc", lib / "09" / "09.asf")),
                         daemon=True)
    t.start()
    t.join(5)
    assert not t.is_alive() and "FIFO" in str(box["r"].value)


@pytest.mark.parametrize("workers", [2, 1])
def test_cancel_stops_a_build_within_a_second(lib, tmp_path, workers):
    tech = toy.Sleeps(sleep=20.0)
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    cancel = threading.Event()
    box = {}
    t = threading.Thread(target=lambda: box.update(r=index.update([tech], workers=workers, cancel=cancel,
                                                                  isolate=True)))
    t.start()
    time.sleep(1.0)
    cancel.set()
    t0 = time.monotonic()
    t.join(10)
    assert not t.is_alive() and time.monotonic() - t0 < 1.0
    report = box["r"]
    assert report.cancelled and not report.computed
    assert "cancelled after computing 0 of 5 clip(s)" in report.summary()


def test_cancelled_build_says_cancelled():
    """The headline the CLI prints and the panel shows, for a build cancelled before any clip."""
    from motion_index.indexers.library.index import BuildReport
    head = BuildReport(["features"], clips=5, cancelled=True, todo=5).headline()
    assert "cancelled after computing 0 of 5 clip(s)" in head and "indexed" not in head


# ---------------------------------------------------------------- 4. orphaned workers

KILL_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[1])
import toy_technique as toy
from motion_index.indexers.library.index import LibraryIndex
index = LibraryIndex(sys.argv[2], cache=sys.argv[3])
index.update([toy.Sleeps(sleep=0.6)], workers=2, progress=lambda d, t, c: print("progress", d, flush=True))
print("finished", flush=True)
"""


def _descendants(pid):
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in pathlib.Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def _running(pid):
    try:
        state = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the worker processes")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_parent_leaves_no_worker_and_the_next_run_completes(lib, tmp_path, sig):
    cache = tmp_path / "cache"
    parent = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(TESTS), str(lib), str(cache)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert parent.stdout.readline().startswith("progress"), parent.stderr.read()
        workers = _descendants(parent.pid)
        assert workers, "no worker process found"
        parent.send_signal(sig)
        parent.wait(10)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and any(_running(p) for p in workers):
            time.sleep(0.1)
        alive = [p for p in workers if _running(p)]
        assert not alive, f"worker processes {alive} outlived their parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
    tech = toy.Sleeps(sleep=0.6)
    index = LibraryIndex(lib, cache=cache)
    report = index.update([tech], workers=1)
    assert report.reused >= 1 and report.reused + len(report.computed) == len(ALL) and not report.skipped
    assert_stored(index, tech, direct(toy.ToyMean(), lib))  # Sleeps stores ToyMean's features


WATCH_SCRIPT = """
import os, sys, time
from motion_index.indexers.library.index import _worker_guard
source = _worker_guard(os.getpid(), prctl=sys.argv[1] == "1")
pid = os.fork()
if pid == 0:
    exec(source)  # as the pool runs it: exec with no namespace of its own
    time.sleep(60)
    os._exit(0)
print(pid, flush=True)
time.sleep(60)
"""


@pytest.mark.parametrize("prctl", ["0", "1"])
def test_worker_guard_alone_ends_the_worker(prctl):
    """Each half of the guard on its own: the parent-watch thread (the fallback where prctl is
    missing) and PR_SET_PDEATHSIG."""
    parent = subprocess.Popen([sys.executable, "-c", WATCH_SCRIPT, prctl], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        time.sleep(0.3)
        assert _running(child)
        parent.kill()
        parent.wait(10)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and _running(child):
            time.sleep(0.05)
        assert not _running(child)
        assert "Traceback" not in parent.stderr.read()
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


# ---------------------------------------------------------------- 6. arguments

def test_top_must_be_positive_or_none(lib, tmp_path):
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    for top in (0, -1, 2.5, True, "3"):
        with pytest.raises(ParameterError, match="top must be"):
            index.search("07_09", toy.ToyMean(), top=top)
    assert len(index.search("07_09", toy.ToyMean(), top=None, workers=1)) == len(ALL)


def test_cli_workers_beyond_four_per_core_are_refused_before_any_work(lib, tmp_path):
    """--workers 100000 would start thousands of processes on a big library: one line, exit 2,
    no cache written; 0 is refused too."""
    limit = 4 * (os.cpu_count() or 1)
    for n in ("100000", str(limit + 1), "0"):
        line = one_line_error(cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c",
                                  "--workers", n), "--workers must be from 1 to", str(limit))
        assert line.endswith(f"not {n}")
    assert not (tmp_path / "c").exists()
    assert cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c",
               "--workers", str(limit)).returncode == 0


def test_cli_top_minus_one_and_empty_query_are_errors(lib, tmp_path):
    one_line_error(cli("search", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c",
                       "--query", "07_09", "--top", "-1"), "--top must be 0 (all matches) or more")
    one_line_error(cli("search", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c",
                       "--query", ""), "the query is empty")



def test_a_query_path_that_is_a_fifo_or_a_folder_says_so(lib, tmp_path):
    """It was `clip /tmp/q.amc is not in the library`, as if a clip id had been given."""
    os.mkfifo(tmp_path / "q.amc")
    (tmp_path / "d.bvh").mkdir()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    for name, kind in (("q.amc", "a FIFO (named pipe)"), ("d.bvh", "a folder")):
        with pytest.raises(LibraryError, match="not a regular file") as info:
            index.query(str(tmp_path / name))
        assert str(info.value) == f"{tmp_path / name}: {kind}, not a regular file: only regular files are read"


# ---------------------------------------------------------------- 9. clip identity

def test_duplicate_stems_get_path_qualified_ids_and_stay_unambiguous(cmu, tmp_path):
    root = tmp_path / "lib"
    make_library(cmu, root / "A", {"07": ["07_09"]})
    make_library(cmu, root / "B", {"07": ["07_09"]})
    shutil.copyfile(cmu / "asfamc" / "07" / "07_10.amc", root / "B" / "07" / "07_09.amc")  # B's file differs
    tech = toy.ToyMean()
    index = LibraryIndex(root, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == ["A/07/07_09", "B/07/07_09"]
    assert any("07_09 is used by 2 files" in n for n in report.notes) and "note clip id 07_09" in report.summary()
    with pytest.raises(LibraryError, match="ambiguous.*A/07/07_09, B/07/07_09"):
        index.query("07_09")
    q = index.query("A/07/07_09")
    assert q.clip == "A/07/07_09" and q.end == 316 - 1 or q.end > 0
    shutil.move(root / "A", tmp_path / "A-away")
    index = LibraryIndex(root, cache=tmp_path / "cache")
    with pytest.raises(LibraryError, match="not in the library"):
        index.query("A/07/07_09")  # never silently B's file
    assert index.query("B/07/07_09").data.frame_map.size == index.query("07_09").data.frame_map.size


def test_symlinked_folders_are_followed_once(cmu, tmp_path):
    root = make_library(cmu, tmp_path / "lib", {"07": ["07_09"]})
    outside = make_library(cmu, tmp_path / "outside", {"09": ["09_06"]})
    (root / "09").symlink_to(outside / "09", target_is_directory=True)
    (root / "07" / "loop").symlink_to(root, target_is_directory=True)  # a loop back to the top
    (root / "again").symlink_to(root / "07", target_is_directory=True)  # a second way into 07
    clips, skipped = scan(root)
    assert sorted(c.clip for c in clips) == ["07_09", "09_06"]
    assert [str(s) for s in skipped] == [f"{root / '07' / 'loop'}: {held(root)}"]


def held(target):
    """The skip reason of a folder link to ``target``, which holds the library (written out here)."""
    return (f"a folder link to {os.path.realpath(target)}, the library or a folder holding it (the library "
            "would hold itself): not followed")


def test_folder_links_holding_the_library_are_not_followed(linked_library, tmp_path):
    """Links to /, to the library's parent and to the library itself: one line each, naming the link
    and its target, and the library's own clips only (the parent holds a clip of its own, which
    following the link would have indexed; following / walked the whole file system)."""
    top = tmp_path / "top"
    lib = linked_library(top / "lib", ["07_09"])
    linked_library(top / "beside", ["09_06"])
    for name, target in (("root", pathlib.Path("/")), ("up", top), ("self", lib)):
        (lib / name).symlink_to(target, target_is_directory=True)
    clips, skipped = scan(lib)
    assert [c.clip for c in clips] == ["07_09"]
    assert sorted(str(s) for s in skipped) == [f"{lib / 'root'}: {held('/')}", f"{lib / 'self'}: {held(lib)}",
                                               f"{lib / 'up'}: {held(top)}"]
    report = LibraryIndex(lib, cache=tmp_path / "cache").update([toy.ToyMean()], workers=1)
    assert report.clips == 1 and report.computed == ["07_09"]
    lines = report.summary().splitlines()[1:]
    assert sorted(lines) == sorted(f"  skipped {s}" for s in skipped)


def test_a_link_to_a_folder_holding_it_is_not_followed_outside_the_library(linked_library, tmp_path):
    """A subject folder linked in from elsewhere is followed; a link in it back to the folder holding
    it would index that folder's other clips (and walk it again) through the library: it is not."""
    lib = linked_library(tmp_path / "lib", ["07_09"])
    disk = linked_library(tmp_path / "disk", ["09_06", "35_01"])
    (lib / "09").symlink_to(disk / "09", target_is_directory=True)
    (disk / "09" / "disk").symlink_to(disk, target_is_directory=True)
    clips, skipped = scan(lib)
    assert [c.clip for c in clips] == ["07_09", "09_06"]
    assert [str(s) for s in skipped] == [f"{lib / '09' / 'disk'}: a folder link to {disk}, which holds the "
                                         "link (it would hold itself): not followed"]


def test_a_subject_folder_linked_twice_is_indexed_once(linked_library, tmp_path):
    """Two links to one folder on another disk: its clip indexed once, under its own id (two files
    of one stem would have made both ids path-qualified), with the features read from the folder."""
    lib = linked_library(tmp_path / "lib", ["07_09"])
    disk = linked_library(tmp_path / "disk", ["09_06"])
    for name in ("a", "b"):
        (lib / name).symlink_to(disk / "09", target_is_directory=True)
    tech = toy.ToyMean()
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    report = index.update([tech], workers=1)
    assert sorted(report.computed) == ["07_09", "09_06"] and not report.skipped and not report.notes
    assert index.clips()["09_06"].path == str(lib / "a" / "09_06.amc")
    want = {**direct(tech, disk), **direct(tech, tmp_path / "lib" / "07")}
    assert_stored(index, tech, want)


def test_symlinked_amc_is_read_with_its_own_subjects_skeleton(cmu, tmp_path):
    root = make_library(cmu, tmp_path / "lib", {"07": ["07_09"]})
    other = make_library(cmu, tmp_path / "other", {"09": ["09_06"]})
    (root / "07" / "jump.amc").symlink_to(other / "09" / "09_06.amc")
    clips = {c.clip: c for c in scan(root)[0]}
    assert clips["jump"].asf == str(other / "09" / "09.asf")
    tech = toy.ToyMean()
    index = LibraryIndex(root, cache=tmp_path / "cache")
    index.update([tech], workers=1)
    got = {e.clip: e for e in index.entries(tech, update=False)}
    want = direct(tech, other)["09_06"]
    assert np.array_equal(got["jump"].features["mean"], want.features["mean"])


def test_unreadable_folder_and_asf_are_reported_as_such(public, cmu):
    library = make_library(cmu, public / "lib")
    cache = public / "cache"
    cache.mkdir()
    readable_by_all(public)
    give_to_other(cache)
    args = ("index", "--library", library, "--technique", "toy_mean", "--cache", cache, "--workers", "1")
    r = cli(*args, user=OTHER)
    assert r.returncode == 0 and "indexed 5 clip(s)" in r.stdout, (r.stdout, r.stderr)
    os.chmod(library / "09", 0)
    os.utime(library / "02" / "02.asf", (1e9, 1e9))  # changed since the build: it must be read again
    os.chmod(library / "02" / "02.asf", 0)
    try:
        r = cli(*args, user=OTHER)
    finally:
        os.chmod(library / "09", 0o755)
        os.chmod(library / "02" / "02.asf", 0o644)
    assert r.returncode == 0, r.stderr
    assert "removed 0" in r.stdout, r.stdout
    assert f"{library / '09'}: folder unreadable (Permission denied)" in r.stdout, r.stdout
    assert f"{library / '02' / '02.asf'}: cannot read file: Permission denied (the skeleton of" in r.stdout, r.stdout
    r = cli(*args, user=OTHER)  # readable again: every clip was kept; 02.asf's bytes did not change
    assert "reused 5 cached" in r.stdout and "indexed 0 clip(s)" in r.stdout and "skipped 0" in r.stdout, r.stdout


# ---------------------------------------------------------------- 11. messages

def test_cached_asf_failure_is_reported_against_the_asf(lib, tmp_path):
    asf = lib / "09" / "09.asf"
    text = asf.read_text()
    asf.write_text(text.replace("angle deg", "angle grad", 1))
    line = text[:text.index("angle deg")].count("\n") + 1
    tech = toy.ToyMean()
    first = LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    second = LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    for report in (first, second):
        (skip,) = report.skipped
        assert (skip.path, skip.line) == (str(asf), line) and "angle unit" in skip.reason
    assert second.reused == 4 and not second.computed


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_technique_parameters_are_refused(value, tmp_path):
    """Other cases of the same kind: ``--param tau=NaN`` ranked silently wrong (NaN compares false)."""
    from motion_index.indexers import technique
    with pytest.raises(ParameterError, match="tau.*must be finite"):
        technique("pca_svd", tau=float(value))
    r = subprocess.run([sys.executable, "-m", "motion_index", "search", "--library", tmp_path, "--technique",
                        "pca_svd", "--param", f"tau={value}", "--query", "x", "--cache", tmp_path / "c"],
                       capture_output=True, text=True, timeout=60)
    one_line_error(r, "must be finite")


def test_catalogue_that_is_a_fifo_is_refused_without_hanging(lib, tmp_path):
    """Other cases of the same kind: sqlite opening a FIFO catalogue would block for good."""
    index = LibraryIndex(lib, cache=tmp_path / "cache")
    index.update([toy.ToyMean()], workers=1)
    index.close()
    db = tmp_path / "cache" / "catalogue.sqlite"
    db.unlink()
    os.mkfifo(db)
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "cache", timeout=30)
    one_line_error(r, "catalogue.sqlite is a FIFO (named pipe), not a regular file")


def test_latin1_labels_beside_the_library_are_read_with_one_warning_line(lib, tmp_path):
    (lib / "labels.tsv").write_bytes("clip\tclasses\tcmu_description\n07_09\twalk\tmarche \u00e0 pied\n"
                                     .encode("latin-1"))
    r = cli("search", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c", "--query", "07_09",
            "--workers", "1", "--json")
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == f"motion_index: warning: {lib / 'labels.tsv'}:2: not UTF-8 text; read as Latin-1"
    import json
    top = json.loads(r.stdout)["matches"][0]
    assert top["clip"] == "07_09"
    from motion_index.io_amc.textfile import TextEncodingWarning
    with pytest.warns(TextEncodingWarning, match="labels.tsv:2"):
        index = LibraryIndex(lib, cache=tmp_path / "c")
    assert index.labels["07_09"].description == "marche \u00e0 pied"


def test_cancel_while_hashing_keeps_the_catalogue(lib, tmp_path):
    """A cancel before any clip is computed (while the folder is hashed) stops at once and drops nothing."""
    tech = toy.ToyMean()
    LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    for amc in lib.rglob("*.amc"):  # every clip changed: all must be hashed again
        os.utime(amc, (2e9, 2e9))
    calls = []
    report = LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1,
                                                                cancel=lambda: calls.append(1) or len(calls) > 2)
    assert report.cancelled and not report.removed and not report.computed
    again = LibraryIndex(lib, cache=tmp_path / "cache").update([tech], workers=1)
    assert again.reused == len(ALL) and not again.computed and not again.removed


def test_file_name_that_is_not_utf8_skips_only_that_file(lib, tmp_path):
    """Other cases of the same kind: a name with a byte that is not UTF-8 stopped every build (the
    catalogue could not store it)."""
    bad = os.path.join(os.fsencode(lib / "07"), b"07_\xff.amc")
    shutil.copyfile(lib / "07" / "07_10.amc", bad)
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", tmp_path / "c", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "indexed 5 clip(s)" in r.stdout and "07_\\xff.amc: the file name is not valid UTF-8" in r.stdout, r.stdout


@pytest.mark.parametrize("target", ["/dev/null", "file"])
def test_cache_path_that_is_a_file_is_refused(lib, tmp_path, target):
    path = tmp_path / "file" if target == "file" else pathlib.Path(target)
    if target == "file":
        path.write_text("mine")
    r = cli("index", "--library", lib, "--technique", "toy_mean", "--cache", path, "--workers", "1")
    one_line_error(r, str(path), "not a folder")
    if target == "file":
        assert path.read_text() == "mine"


def test_huge_sparse_clip_is_skipped_from_its_size_without_hashing(lib, tmp_path, monkeypatch):
    """Other cases of the same kind: a 1 GB sparse .amc was hashed (read whole) before being refused."""
    from motion_index.indexers.library import cache as cache_module
    big = lib / "07" / "07_99.amc"
    with open(big, "wb") as f:
        f.truncate(1 << 30)
    hashed = []
    real = cache_module.file_sha256
    monkeypatch.setattr(cache_module, "file_sha256", lambda p, *a: hashed.append(str(p)) or real(p, *a))
    report = LibraryIndex(lib, cache=tmp_path / "cache").update([toy.ToyMean()], workers=1)
    assert str(big) not in hashed and sorted(report.computed) == ALL
    (skip,) = report.skipped
    assert skip.path == str(big) and "1024 MB, more than the 128 MB an AMC file may have" in skip.reason
