"""The one error type of the Acclaim reader: file, line and a plain reason."""


class AcclaimError(ValueError):
    """A file that cannot be read as ASF or AMC.

    ``path`` and ``line`` (1-based, or None when the problem is not on one line) say where,
    ``reason`` says why in words a user can act on.
    """

    def __init__(self, path, line, reason):
        self.path = str(path) if path is not None else "<text>"
        self.line = line
        self.reason = reason
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {reason}")
