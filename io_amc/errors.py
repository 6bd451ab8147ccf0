"""The project's one error family: every error meant for the user derives from MotionIndexError.

A MotionIndexError says where (``path`` and ``line``, when they apply) and why (``reason``, in words a
user can act on). Readers, the library, labels and technique parameters raise subclasses; operators
and the CLI catch this family only, so anything else is a bug and is reported as one.
"""


class MotionIndexError(Exception):
    """An error for the user: ``path`` and 1-based ``line`` (either may be None) and ``reason``."""

    def __init__(self, reason, path=None, line=None):
        self.path = str(path) if path is not None else None
        self.line = line
        self.reason = str(reason)
        if self.path is None:
            text = self.reason
        else:
            text = f"{self.path}: {self.reason}" if line is None else f"{self.path}:{line}: {self.reason}"
        super().__init__(text)


class AcclaimError(MotionIndexError, ValueError):
    """A file that cannot be read as a motion or skeleton (ASF, AMC): file, line and reason."""

    def __init__(self, path, line, reason):
        super().__init__(reason, "<text>" if path is None else path, line)


class ParameterError(MotionIndexError, ValueError):
    """A bad technique parameter, body part, query or other argument."""


class FileWarning(UserWarning):
    """Something a reader doubts about a file it could read: the CLI prints it as one line."""


class SkeletonWarning(FileWarning):
    """A skeleton read, but likely wrongly: a size no unit makes a person's, a figure lying down."""


class MotionWarning(FileWarning):
    """A motion read, but not as its file says: a BVH ``Frames:`` count other than its data lines."""


# bidi controls (embeddings, overrides, isolates, marks) and line/paragraph separators: they reorder
# or break what a terminal shows, so a name holding them can pass for another
_INVISIBLE = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029")


def printable(text):
    """``text`` safe to write to a terminal: control characters (C0 with newline and tab, DEL, C1)
    and bidi controls shown escaped as Python's repr shows them (ESC as ``\\x1b``, U+202E as
    ``\\u202e``), bytes of a name that is not UTF-8 as ``\\xff``; everything else, non-ASCII letters
    included, unchanged. For messages only: files we write keep the true names."""
    text = str(text)
    if text.isprintable() or not any(_escaped(c) for c in text):
        return text
    return "".join(_escape(c) if _escaped(c) else c for c in text)


def _escaped(c):
    o = ord(c)
    return o < 0x20 or 0x7f <= o < 0xa0 or c in _INVISIBLE or 0xd800 <= o < 0xe000


def _escape(c):
    o = ord(c)
    if 0xdc80 <= o < 0xdd00:   # a byte that is not UTF-8, kept by Python as a lone surrogate
        return f"\\x{o - 0xdc00:02x}"
    return repr(c)[1:-1] if c not in _INVISIBLE else f"\\u{o:04x}"
