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
