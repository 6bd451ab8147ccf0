"""Reading a user's file safely: regular files only, the size checked before reading, text as UTF-8
(with or without a BOM) or, failing that, Latin-1 with a warning.

A FIFO, a device or a socket named like a clip must never be opened for a blocking read (it can hang
for good or read without end), and a sparse or absurd file must be refused before it fills memory.
"""

import os
import re
import stat
import warnings

from .errors import AcclaimError, FileWarning

BOM = b"\xef\xbb\xbf"

_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder"))


class TextEncodingWarning(FileWarning):
    """A text file that is not UTF-8 and was read as Latin-1."""


def kind_of(mode):
    """'a FIFO (named pipe)', 'a socket', ... for a stat mode that is not a regular file, else None."""
    if stat.S_ISREG(mode):
        return None
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def not_regular(path):
    """What ``path`` is when it is not a regular file (symlinks followed), else None (also None when
    it cannot be stat'ed: the reader then says why)."""
    try:
        return kind_of(os.stat(path).st_mode)
    except OSError:
        return None


def open_regular(path, error=AcclaimError):
    """(binary file object, size) of a regular file, opened without blocking on FIFOs; anything else
    raises ``error(path, None, reason)``."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as e:
        raise error(path, None, f"cannot read file: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        kind = kind_of(st.st_mode)
        if kind:
            raise error(path, None, f"{kind}, not a regular file: only regular files are read")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb"), st.st_size
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path, max_bytes, what, error=AcclaimError):
    """The bytes of a regular file of at most ``max_bytes`` (checked before reading and while reading,
    for a file that grows); ``what`` names the kind of file in the message."""
    f, size = open_regular(path, error)
    with f:
        if size > max_bytes:
            raise error(path, None, f"file is {_size(size)}, more than the {_size(max_bytes)} {what} may have")
        try:
            data = f.read(max_bytes + 1)
        except OSError as e:
            raise error(path, None, f"cannot read file: {e.strerror or e}") from None
    if len(data) > max_bytes:
        raise error(path, None, f"file grew past the {_size(max_bytes)} {what} may have while being read")
    return data


def _size(n):
    return f"{n / 2**20:.0f} MB" if n >= 2**20 else f"{n} bytes"


def decode(data, path):
    """Text of a file's bytes: UTF-8 (a leading BOM dropped), else Latin-1 with a
    :class:`TextEncodingWarning` naming the file and the first line that is not UTF-8."""
    if isinstance(data, str):
        return data[1:] if data.startswith("\ufeff") else data
    if data.startswith(BOM):
        data = data[len(BOM):]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        warnings.warn(TextEncodingWarning(f"{path}:{line}: not UTF-8 text; read as Latin-1"), stacklevel=2)
        return data.decode("latin-1")


_BREAK = re.compile(r"\r\n|\r|\n")
_OTHER_BREAKS = re.compile("[\v\f\x1c\x1d\x1e\x85\u2028\u2029]")


def text_lines(text):
    """The lines of ``text`` as editors and ``grep -n`` count them: broken at \\n, \\r\\n and \\r
    only. (``str.splitlines`` also breaks at form feeds, vertical tabs and Unicode separators,
    which would shift the line numbers that errors name.)"""
    if not _OTHER_BREAKS.search(text):
        return text.splitlines()
    lines = _BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()
    return lines
