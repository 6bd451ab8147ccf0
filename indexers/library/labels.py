"""Clip labels (labels.tsv: CMU descriptions and action classes) and evaluation queries (queries.tsv)."""

import math
import os
import re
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

    @property
    def actor(self):
        """The subject column, else the CMU clip id's subject number ("35" of "35_01"), as
        :func:`subject_id` spells it: every comparison of subjects goes through here."""
        return subject_id(self.subject or self.clip.split("_")[0])


def subject_id(text):
    """One spelling per subject: an id of ASCII digits is a number, written as CMU writes it, with
    at least two digits ("7", "07", "007" and the "07" of clip 07_01 are all subject "07"; "143"
    stays): the folds, dealt from the sorted subjects, stay those of the CMU labels. Any other id
    is kept as written."""
    text = text.strip()
    return f"{int(text):02d}" if text.isascii() and text.isdigit() else text


@dataclass
class QuerySpec:
    """One evaluation query: a segment of a library clip (1-based inclusive frames) and its class."""

    name: str
    clip: str
    start: int
    end: int
    cls: str
    line: int | None = None   # of queries.tsv, for messages


def _rows(path, required):
    """Header-keyed rows of a tab-separated file, with their 1-based line numbers."""
    data = read_bytes(path, MAX_TABLE_BYTES, "a table", LabelsError)
    if b"\0" in data[:65536]:
        raise LabelsError(path, None, "binary data, not a tab-separated text file")
    lines = text_lines(decode(data, path))
    if not lines:
        raise LabelsError(path, None, "empty file")
    header = [h.strip() for h in lines[0].split("\t")]
    twice = sorted({h for h in header if h and header.count(h) > 1})
    if twice:   # the last column of the name would win, without a word
        raise LabelsError(path, 1, f"column(s) {', '.join(twice)} named twice in the header: keep one of each")
    missing = [c for c in required if c not in header]
    if missing:
        raise LabelsError(path, 1, f"missing column(s) {', '.join(missing)}; header is {', '.join(header)}")
    last = max(header.index(c) for c in required)
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = line.split("\t")
        # a tab inside a cell, or a cell left out, moved the cells after it: a description's tab
        # made its second half the classes, without a word (a row of too few cells had none)
        if any(c.strip() for c in cells[len(header):]):
            raise LabelsError(path, number, f"{len(cells)} tab-separated cells, but the header has {len(header)} "
                                            "columns (a tab inside a cell?)")
        if len(cells) <= last:
            absent = [c for c in required if header.index(c) >= len(cells)]
            raise LabelsError(path, number, f"{len(cells)} tab-separated cells, but the header has {len(header)} "
                                            f"columns: no {', '.join(absent)} cell (an empty one is written as a tab)")
        if len(cells) < len(header):
            cells += [""] * (len(header) - len(cells))
        yield number, dict(zip(header, (c.strip() for c in cells)))


def split_classes(text):
    return tuple(c.strip() for c in text.split(",") if c.strip())


def _whole(text, path, number, what):
    """A whole number written in ASCII digits (int() also takes "1_0" and full-width digits)."""
    if not (text.isascii() and text.isdigit()):
        raise LabelsError(path, number, f"{what} must be whole numbers (digits 0-9), not {text[:20]!r}")
    return int(text)


_DECIMAL = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def _rate(text, path, number):
    """The fps cell: a finite, non-negative decimal number (0, like an empty cell, is unknown);
    float() also takes "nan", "inf", "-120", "1_20" and full-width digits."""
    try:
        value = float(text)
    except ValueError:
        raise LabelsError(path, number, f"fps must be a number, not {text[:20]!r}") from None
    if not math.isfinite(value):
        raise LabelsError(path, number, f"fps is {text[:20]!r}: a frame rate must be a finite number")
    if value < 0:
        raise LabelsError(path, number, f"fps is {text[:20]!r}: a frame rate cannot be negative")
    if not _DECIMAL.fullmatch(text):
        raise LabelsError(path, number, f"fps must be written in digits 0-9 (such as 120 or 29.97), not {text[:20]!r}")
    return value


def read_labels(path):
    """``{clip: Label}`` from a labels.tsv (clip, subject, frames, fps, cmu_description, classes);
    a clip listed twice is refused (which row would count?)."""
    labels, lines = {}, {}
    for number, row in _rows(path, ("clip", "classes")):
        frames = _whole(row["frames"], path, number, "frames") if row.get("frames") else 0
        fps = _rate(row["fps"], path, number) if row.get("fps") else 0.0
        clip = row["clip"]
        if not clip:
            raise LabelsError(path, number, "empty clip id")
        if clip in labels:
            raise LabelsError(path, number, f"clip {clip} is labelled on line {lines[clip]} too: keep one row per clip")
        lines[clip] = number
        labels[clip] = Label(clip, row.get("subject", ""), frames, fps, row.get("cmu_description", ""),
                             split_classes(row["classes"]))
    if not labels:   # every query would score n/a
        raise LabelsError(path, None, "no labelled clips")
    return labels


def read_queries(path):
    """Evaluation queries from a queries.tsv (query, clip, start_frame, end_frame, class)."""
    queries, lines = [], {}
    for number, row in _rows(path, ("query", "clip", "start_frame", "end_frame", "class")):
        start = _whole(row["start_frame"], path, number, "start_frame and end_frame")
        end = _whole(row["end_frame"], path, number, "start_frame and end_frame")
        if not 1 <= start <= end:
            raise LabelsError(path, number, f"bad frame range {start}-{end}")
        if not row["clip"]:
            raise LabelsError(path, number, "empty clip id")
        if not row["class"]:
            raise LabelsError(path, number, "empty class: a query needs the class its relevant clips have")
        if "," in row["class"]:   # a clip's classes are split at commas: no clip could have this one
            raise LabelsError(path, number, f"class {row['class'][:40]!r} holds a comma: a query has one class")
        name = row["query"] or row["clip"]
        if name in lines:   # results and the report are keyed by name: one would be searched as the other
            raise LabelsError(path, number, f"query {name!r} is named on line {lines[name]} too: give each query "
                                            "its own name (an unnamed query is named after its clip)")
        lines[name] = number
        queries.append(QuerySpec(name, row["clip"], start, end, row["class"], number))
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
