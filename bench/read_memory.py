"""Peak memory and time of reading one large AMC (frames of a shared clip repeated, numbered on),
each size in a fresh process so the peaks do not mix. Says what the AMC size limit costs.

    .venv/bin/python bench/read_memory.py [MB ...]     (default: 32 120)
"""

import os
import pathlib
import subprocess
import sys
import tempfile

CHILD = """
import resource, sys, time
from motion_index.io_amc.amc import read_amc
from motion_index.io_amc.asf import read_asf
skel = read_asf(sys.argv[1])
t0 = time.perf_counter()
m = read_amc(sys.argv[2], skel)
dt = time.perf_counter() - t0
print(m.frame_count, dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def write_amc(src, out, megabytes):
    """``out``: the header of ``src`` and its frames repeated until the file is ``megabytes`` long."""
    lines = pathlib.Path(src).read_text(encoding="latin-1").splitlines()
    first = next(i for i, s in enumerate(lines) if s.strip().isdigit())
    header, body = lines[:first], lines[first:]
    heads = [i for i, s in enumerate(body) if s.strip().isdigit()]
    frames = [body[a + 1:b] for a, b in zip(heads, heads[1:] + [len(body)])]
    target, n = megabytes * 2**20, 0
    with open(out, "w", encoding="latin-1", newline="\n") as f:
        f.write("\n".join(header) + "\n")
        while f.tell() < target:
            block = frames[n % len(frames)]
            n += 1
            f.write(f"{n}\n" + "\n".join(block) + "\n")
    return n


def main():
    root = pathlib.Path(__file__).resolve().parents[1]
    data = pathlib.Path(os.environ.get("MOTION_INDEX_DATA", root.parent / "shared" / "cmu")) / "asfamc" / "07"
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        return 0
    sizes = [int(a) for a in sys.argv[1:]] or [32, 120]
    print(f"{'MB':>6} {'frames':>9} {'read s':>8} {'peak RSS MB':>12} {'RSS / file':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for mb in sizes:
            path = os.path.join(tmp, "big.amc")
            write_amc(data / "07_01.amc", path, mb)
            size = os.path.getsize(path)
            out = subprocess.run([sys.executable, "-c", CHILD, str(data / "07.asf"), path],
                                 capture_output=True, text=True, check=True).stdout.split()
            frames, seconds, peak_kb = int(out[0]), float(out[1]), int(out[2])
            print(f"{size / 2**20:6.0f} {frames:9d} {seconds:8.2f} {peak_kb / 1024:12.0f} "
                  f"{peak_kb * 1024 / size:10.1f}")
            os.unlink(path)


if __name__ == "__main__":
    main()
