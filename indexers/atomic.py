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


def _write_temp(path, write, binary, suffix, mode):
    """A temporary file beside ``path`` holding what ``write(f)`` wrote (removed on failure)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=suffix)
    try:
        os.chmod(tmp, (0o666 & ~current_umask()) if mode is None else mode)
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
    except BaseException:
        _remove(tmp)
        raise
    return tmp


def _remove(path):
    try:
        os.unlink(path)
    except OSError:
        pass


def atomic_write(path, write, binary=True, suffix="", mode=None):
    """Call ``write(f)`` on a temporary file beside ``path``, then move it into place.

    On any failure the temporary file is removed and the old ``path`` is left as it was.
    ``mode`` sets the permissions; by default the file gets what ``open`` would give it (0666 less
    the umask), not mkstemp's private 0600, so a cache shared by a group works for all of it."""
    tmp = _write_temp(path, write, binary, suffix, mode)
    try:
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def atomic_create(path, write, binary=True, suffix="", mode=None):
    """As :func:`atomic_write`, but only while ``path`` does not exist: the whole file is linked
    into place (a link fails on a name that exists, where a rename replaces it). False, and
    nothing written, when another process made ``path`` first. Where the file system has no hard
    links, falls back on :func:`atomic_write` (the last writer wins, as before)."""
    tmp = _write_temp(path, write, binary, suffix, mode)
    try:
        os.link(tmp, path)
    except FileExistsError:
        return False
    except OSError:   # no hard links here (FAT, some network shares); a full disk fails below too
        os.replace(tmp, path)
        return True
    finally:
        _remove(tmp)
    return True


def check_writable(path, what, error, suffix=""):
    """Refuse, with ``error(message, path)``, a folder ``path`` that ``what`` cannot be written in
    (or, when it is not there yet, made in), by a real write of a probe file: ``os.access``
    guesses, and root passes it."""
    folder = os.path.abspath(path)   # or, when it is not there yet, the folder it will be made in
    while not os.path.lexists(folder) and os.path.dirname(folder) != folder:
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise error(f"cannot be made: {folder} is not a folder", path)
    try:
        fd, probe = tempfile.mkstemp(prefix=".tmp-probe-", suffix=suffix, dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        where = "in this folder" if folder == os.path.abspath(path) else f"in {folder}, where it would be made"
        raise error(f"{what} cannot be written {where}: {e.strerror or e}", path) from None
