"""Writing a file so that readers see the old file or the whole new one, never half of it."""

import os
import tempfile


def atomic_write(path, write, binary=True, suffix="", mode=None):
    """Call ``write(f)`` on a temporary file beside ``path``, then move it into place.

    On any failure the temporary file is removed and the old ``path`` is left as it was.
    ``mode`` sets the permissions (mkstemp makes files private)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=suffix)
    try:
        if mode is not None:
            os.chmod(tmp, mode)
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
