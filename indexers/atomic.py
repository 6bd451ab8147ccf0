"""Writing a file so that readers see the old file or the whole new one, never half of it."""

import os
import tempfile


def current_umask():
    """The process's umask, read without changing it where the system allows (os.umask can only
    set it, and setting it briefly would race with other threads creating files)."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def atomic_write(path, write, binary=True, suffix="", mode=None):
    """Call ``write(f)`` on a temporary file beside ``path``, then move it into place.

    On any failure the temporary file is removed and the old ``path`` is left as it was.
    ``mode`` sets the permissions; by default the file gets what ``open`` would give it (0666 less
    the umask), not mkstemp's private 0600, so a cache shared by a group works for all of it."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=suffix)
    try:
        os.chmod(tmp, (0o666 & ~current_umask()) if mode is None else mode)
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
