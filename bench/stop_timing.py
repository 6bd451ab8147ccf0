"""How fast a build stops: the time from Cancel to ``update`` returning (a technique taking 20 s a
clip, so only the cancel can end it), and from killing a parallel build's parent to its worker
processes being gone (Linux: reads /proc for the workers).

    .venv/bin/python bench/stop_timing.py
"""

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
import toy_technique as toy  # noqa: E402

from motion_index.indexers.library.index import LibraryIndex  # noqa: E402

KILL = """
import sys
sys.path.insert(0, sys.argv[1])
import toy_technique as toy
from motion_index.indexers.library.index import LibraryIndex
LibraryIndex(sys.argv[2], cache=sys.argv[3]).update([toy.Sleeps(sleep=20.0)], workers=2,
                                                    progress=lambda *a: None)
"""


def children(pid):
    out = []
    for task in pathlib.Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def running(pid):
    try:
        return pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def main():
    data = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", ROOT.parent / "shared" / "cmu")) / "asfamc" / "07"
    with tempfile.TemporaryDirectory() as tmp:
        lib = pathlib.Path(tmp, "lib", "07")
        lib.mkdir(parents=True)
        for f in ("07.asf", "07_09.amc", "07_10.amc", "07_11.amc"):
            shutil.copy(data / f, lib / f)
        for workers in (2, 1):
            index = LibraryIndex(lib.parent, cache=pathlib.Path(tmp, f"cancel{workers}"))
            cancel = threading.Event()
            t = threading.Thread(target=index.update, args=([toy.Sleeps(sleep=20.0)],),
                                 kwargs=dict(workers=workers, cancel=cancel, isolate=True))
            t.start()
            time.sleep(1.0)
            cancel.set()
            t0 = time.monotonic()
            t.join()
            print(f"cancel, {workers} worker(s): update returned {time.monotonic() - t0:.3f} s after the cancel")
        if not sys.platform.startswith("linux"):
            return
        for sig in (signal.SIGKILL, signal.SIGTERM):
            p = subprocess.Popen([sys.executable, "-c", KILL, str(ROOT / "tests"), str(lib.parent),
                                  str(pathlib.Path(tmp, f"kill{int(sig)}"))])
            end = time.monotonic() + 30
            while len(children(p.pid)) < 2 and time.monotonic() < end:
                time.sleep(0.05)
            workers = children(p.pid)
            p.send_signal(sig)
            t0 = time.monotonic()
            p.wait()
            while any(running(w) for w in workers) and time.monotonic() - t0 < 10:
                time.sleep(0.002)
            left = [w for w in workers if running(w)]
            print(f"{sig.name} to the parent: {len(workers)} workers gone {time.monotonic() - t0:.3f} s after it"
                  + (f" (still running: {left})" if left else ""))


if __name__ == "__main__":
    main()
