"""Clip labels (labels.tsv: CMU descriptions and action classes) and evaluation queries (queries.tsv)."""

import os
from dataclasses import dataclass, field

from ...io_amc.errors import MotionIndexError
from ...io_amc.textfile import decode, read_bytes, text_lines

MAX_TABLE_BYTES = 64 * 2**20  # labels.tsv of the whole CMU database is about 1 MB


class LabelsError(MotionIndexError, ValueError):
    """A labels or queries file that cannot be read: names the file, line and reason."""

    def __init__(self, path, line, reason):
        super().__init__(reason, path, line)


@dataclass
class Label:
    clip: str
    subject: str = ""
    frames: int = 0
    fps: float = 0.0
    description: str = ""
    classes: tuple = field(default_factory=tuple)


@dataclass
class QuerySpec:
    """One evaluation query: a segment of a library clip (1-based inclusive frames) and its class."""

    name: str
    clip: str
    start: int
    end: int
    cls: str


def _rows(path, required):
    """Header-keyed rows of a tab-separated file, with their 1-based line numbers."""
    data = read_bytes(path, MAX_TABLE_BYTES, "a table", LabelsError)
    if b"\0" in data[:65536]:
        raise LabelsError(path, None, "binary data, not a tab-separated text file")
    lines = text_lines(decode(data, path))
    if not lines:
        raise LabelsError(path, None, "empty file")
    header = [h.strip() for h in lines[0].split("\t")]
    missing = [c for c in required if c not in header]
    if missing:
        raise LabelsError(path, 1, f"missing column(s) {', '.join(missing)}; header is {', '.join(header)}")
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = line.split("\t")
        if len(cells) < len(header):
            cells += [""] * (len(header) - len(cells))
        yield number, dict(zip(header, (c.strip() for c in cells)))


def split_classes(text):
    return tuple(c.strip() for c in text.split(",") if c.strip())


def read_labels(path):
    """``{clip: Label}`` from a labels.tsv (clip, subject, frames, fps, cmu_description, classes)."""
    labels = {}
    for number, row in _rows(path, ("clip", "classes")):
        try:
            frames = int(row.get("frames") or 0)
            fps = float(row.get("fps") or 0)
        except ValueError:
            raise LabelsError(path, number, "frames and fps must be numbers") from None
        clip = row["clip"]
        if not clip:
            raise LabelsError(path, number, "empty clip id")
        labels[clip] = Label(clip, row.get("subject", ""), frames, fps, row.get("cmu_description", ""),
                             split_classes(row["classes"]))
    return labels


def read_queries(path):
    """Evaluation queries from a queries.tsv (query, clip, start_frame, end_frame, class)."""
    queries = []
    for number, row in _rows(path, ("query", "clip", "start_frame", "end_frame", "class")):
        try:
            start, end = int(row["start_frame"]), int(row["end_frame"])
        except ValueError:
            raise LabelsError(path, number, "start_frame and end_frame must be whole numbers") from None
        if not 1 <= start <= end:
            raise LabelsError(path, number, f"bad frame range {start}-{end}")
        queries.append(QuerySpec(row["query"] or row["clip"], row["clip"], start, end, row["class"]))
    if not queries:
        raise LabelsError(path, None, "no queries")
    return queries


def find_labels(library):
    """labels.tsv in the library folder or its parent (the shared CMU layout), else None."""
    library = os.path.abspath(library)
    for folder in (library, os.path.dirname(library)):
        candidate = os.path.join(folder, "labels.tsv")
        if os.path.isfile(candidate):
            return candidate
    return None
