"""A Blender-free BVH reader: hierarchy, offsets, channels, frame time and the MOTION block.

Any channel order and count per joint (3 rotations, 6 with positions, or any subset), end sites,
CR, LF or CRLF line ends and tabs. The MOTION block becomes one (frames, channels) float array in
one numpy conversion; per-line value counts are checked vectorised over the block's bytes. Bad
input raises :class:`AcclaimError` (the file error of :mod:`io_amc.errors`) with file and line:
non-numbers, NaN/inf, a frame with the wrong number of values, a truncated last frame (naming the
last complete one), huge or non-regular files. A ``Frames:`` count other than the number of data
lines is not an error: every data line is read, as Blender's importer reads them, with a
:class:`~io_amc.errors.MotionWarning` naming the file, the count stated and the count found (kept
in ``Bvh.warnings``). A joint name used twice is read as Blender's importer names it (``Hand``,
``Hand.001``), with a :class:`~io_amc.errors.SkeletonWarning` naming the line.

Semantics follow Blender's BVH importer: a joint's position channels, when present, replace its
OFFSET (a missing position component keeps the OFFSET's); rotations are Euler angles in degrees
applied in the listed order as intrinsic rotations (``Zrotation Xrotation Yrotation`` is
R = Rz Rx Ry); a joint's world head is parent head + parent rotation x local translation.
"""

import os
import stat
import warnings
from dataclasses import dataclass, field

import numpy as np

from .errors import AcclaimError, MotionWarning, SkeletonWarning
from .frame_rate import MAX_FPS, MIN_FPS
from .rotations import euler_matrix

MAX_BYTES = 128 * 2**20   # as an AMC's: a 500 MB file took 80 s and 7.2 GB to read
MAX_JOINTS = 10_000       # as an ASF's bones: more is not a body (a million took 51 s to refuse)
MAX_VALUE = 1e9  # larger offsets, positions or angles are no motion (and overflow the kinematics)
_CHANNELS = {"xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation"}


@dataclass
class BvhJoint:
    """``parent`` index (-1 for the root), ``offset`` (3,) file units, ``channels`` as written
    (e.g. ``("Xposition", ..., "Zrotation")``), ``end_site`` offset of an End Site or None,
    ``line`` 1-based line of its ROOT/JOINT keyword."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple
    end_site: np.ndarray | None = None
    line: int = 0
    children: list = field(default_factory=list)

    @property
    def rotation_order(self):
        """Rotation axes in file order, e.g. ``"ZXY"``."""
        return "".join(c[0].upper() for c in self.channels if c.lower().endswith("rotation"))


@dataclass
class Bvh:
    """A parsed BVH file: ``joints`` in file order (parents first), ``motion`` (frames, channels)
    as in the file, ``frame_time`` seconds. ``complete`` is False when a truncated last frame was
    dropped (``keep_complete=True``). ``warnings``: "path:line: reason" of what was read past (a
    joint name used twice, a Frames count other than the frames in the file)."""

    path: str
    joints: list
    frame_time: float
    motion: np.ndarray
    complete: bool = True
    warnings: list = field(default_factory=list)

    @property
    def names(self):
        return [j.name for j in self.joints]

    @property
    def frame_count(self):
        return len(self.motion)

    @property
    def fps(self):
        """Frames per second from Frame Time, snapped to a whole number within 0.01 (0.0083333 -> 120)."""
        rate = 1.0 / self.frame_time
        return float(round(rate)) if abs(rate - round(rate)) < 0.01 else rate

    def columns(self):
        """First motion column of every joint (its channels follow in file order)."""
        counts = np.array([len(j.channels) for j in self.joints], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]])


def read_bvh(path, keep_complete=False, max_bytes=MAX_BYTES):
    """Read a BVH file (a regular file of at most ``max_bytes``)."""
    path = os.fspath(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise AcclaimError(path, None, f"cannot read file: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise AcclaimError(path, None, "not a regular file")
        if st.st_size > max_bytes:
            raise AcclaimError(path, None, f"file is larger than {_size(max_bytes)} ({_size(st.st_size)}), the most "
                                           "a BVH file may have")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise AcclaimError(path, None, f"cannot read file: {e.strerror or e}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise AcclaimError(path, None, f"file grew larger than {_size(max_bytes)} while being read")
    return parse_bvh(data, path, keep_complete)


def _size(n):
    return f"{n / 2**20:.0f} MB" if n >= 2**20 else f"{n} bytes"


def parse_bvh(data, path="<text>", keep_complete=False):
    """Parse BVH bytes or text; see :func:`read_bvh`."""
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogateescape")
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte order mark (some Windows tools write one)
        data = data[3:]
    if b"\0" in data[:4096]:
        raise AcclaimError(path, None, "binary data, not a BVH text file")
    data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    lines = data.split(b"\n")
    notes = []
    joints, line_no = _parse_hierarchy(lines, path, notes)
    for note in notes:
        warnings.warn(SkeletonWarning(note), stacklevel=3)
    frames, frame_time, line_no, frames_line = _parse_header(lines, line_no, path)
    motion, complete = _parse_motion(lines, line_no, frames, sum(len(j.channels) for j in joints), path,
                                     keep_complete)
    found = len(motion) + (0 if complete else 1)   # a truncated last frame dropped still was a frame
    if found != frames:  # Blender's importer reads every data line; the count only sizes the scene
        notes.append(f"{path}:{frames_line}: Frames says {frames}, the file holds {found} frames: the "
                     f"{len(motion)} frames the file holds are read, as Blender's importer reads them")
        warnings.warn(MotionWarning(notes[-1]), stacklevel=3)
    return Bvh(path, joints, frame_time, motion, complete, notes)


def _words(line):
    try:
        return line.decode("utf-8").split()
    except UnicodeDecodeError:
        return line.decode("latin-1").split()


def _floats(words, n, path, line, what):
    if len(words) != n:
        raise AcclaimError(path, line, f"{what} needs {n} numbers, found {len(words)}")
    try:
        v = np.array([float(w) for w in words])
    except ValueError:
        raise AcclaimError(path, line, f"{what}: not a number in {' '.join(words)!r}") from None
    if not np.all(np.isfinite(v)):
        raise AcclaimError(path, line, f"{what}: NaN or infinite value")
    if np.any(np.abs(v) > MAX_VALUE):
        raise AcclaimError(path, line, f"{what}: value out of range (more than {MAX_VALUE:g})")
    return v


def _parse_hierarchy(lines, path, notes):
    """Joints from HIERARCHY up to MOTION; returns (joints, index of the MOTION line). What is read
    past (a joint name used twice) goes to ``notes``."""
    i, n = 0, len(lines)
    while i < n and not _words(lines[i]):
        i += 1
    if i >= n or _words(lines[i])[0].upper() != "HIERARCHY":
        raise AcclaimError(path, i + 1 if i < n else None, "not a BVH file: HIERARCHY expected")
    joints, stack, pending, opened, names = [], [], None, None, set()
    # stack holds joint indices (or "end" for an End Site block); pending is the block being opened
    i += 1
    while i < n:
        words = _words(lines[i])
        if not words:
            i += 1
            continue
        ln = i + 1
        if len(words) > 1 and words[-1] == "{" and words[0].upper() in ("ROOT", "JOINT", "END"):
            words, brace = words[:-1], True   # "JOINT x {": the block opens on the joint's own line
        else:
            brace = False
        key = words[0].upper()
        if pending is not None and key != "{":   # else its OFFSET would go to the enclosing joint
            raise AcclaimError(path, ln, f"'{{' expected to open the block of line {opened}")
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and stack:
                raise AcclaimError(path, ln, "ROOT inside another joint")
            if key == "JOINT" and not stack:
                raise AcclaimError(path, ln, "JOINT outside a ROOT")
            if key == "ROOT" and joints:
                raise AcclaimError(path, ln, "a second ROOT: only one skeleton per file is read")
            if len(words) < 2:
                raise AcclaimError(path, ln, f"{key} without a name")
            name = " ".join(words[1:])
            if name in names:   # as Blender's importer: the later joint gets a .001 suffix
                first, k = name, 1
                while (name := f"{first}.{k:03d}") in names:
                    k += 1
                notes.append(f"{path}:{ln}: joint name {first!r} is used twice: this one is read as {name!r}, "
                             "as Blender's importer names it")
            if stack and stack[-1] == "end":
                raise AcclaimError(path, ln, "JOINT inside an End Site")
            if len(joints) >= MAX_JOINTS:
                raise AcclaimError(path, ln, f"more than {MAX_JOINTS} joints: not a skeleton this program reads")
            names.add(name)
            parent = stack[-1] if stack else -1
            joints.append(BvhJoint(name, parent, None, None, None, ln))
            if parent >= 0:
                joints[parent].children.append(len(joints) - 1)
            pending, opened = len(joints) - 1, ln
        elif key == "END":
            if not stack or stack[-1] == "end":
                raise AcclaimError(path, ln, "End Site outside a joint")
            pending, opened = "end", ln
        elif key == "{":
            if pending is None:
                raise AcclaimError(path, ln, "'{' without ROOT, JOINT or End Site")
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                raise AcclaimError(path, ln, "unbalanced '}'")
            top = stack.pop()
            if top == "end":
                if joints[stack[-1]].end_site is None:
                    raise AcclaimError(path, ln, "End Site without OFFSET")
            else:
                j = joints[top]
                if j.offset is None or j.channels is None:
                    raise AcclaimError(path, j.line, f"joint {j.name!r} lacks OFFSET or CHANNELS")
        elif key == "OFFSET":
            if not stack:
                raise AcclaimError(path, ln, "OFFSET outside a joint")
            v = _floats(words[1:], 3, path, ln, "OFFSET")
            if stack[-1] == "end":
                joints[stack[-2]].end_site = v
            else:
                joints[stack[-1]].offset = v
        elif key == "CHANNELS":
            if not stack or stack[-1] == "end":
                raise AcclaimError(path, ln, "CHANNELS outside a joint")
            try:
                count = int(words[1])
            except (IndexError, ValueError):
                raise AcclaimError(path, ln, "CHANNELS needs a count") from None
            chans = tuple(words[2:])
            if count != len(chans):
                raise AcclaimError(path, ln, f"CHANNELS says {count} but lists {len(chans)}")
            bad = [c for c in chans if c.lower() not in _CHANNELS]
            if bad:
                raise AcclaimError(path, ln, f"unknown channel {bad[0]!r}")
            if len({c.lower() for c in chans}) != len(chans):
                raise AcclaimError(path, ln, "a channel listed twice")
            joints[stack[-1]].channels = chans
        elif key == "MOTION":
            if stack:
                raise AcclaimError(path, ln, "MOTION before the hierarchy is closed (missing '}')")
            if not joints:
                raise AcclaimError(path, ln, "no ROOT in the hierarchy")
            return joints, i
        else:
            raise AcclaimError(path, ln, f"unexpected {words[0]!r} in the hierarchy")
        if brace:
            stack.append(pending)
            pending = None
        i += 1
    raise AcclaimError(path, n, "truncated file: no MOTION section")


def _parse_header(lines, i, path):
    """(frames, frame time, index of the first motion line, 1-based line of ``Frames:``) after the
    MOTION line ``i``."""
    vals, where = {}, {}
    i += 1
    for key in ("frames", "frame time"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise AcclaimError(path, i, f"truncated file: no '{key.title()}:' line")
        text = lines[i].decode("latin-1")
        head, _, value = text.partition(":")
        if " ".join(head.split()).lower() != key:   # "Frame<TAB>Time:" and "Frame  Time:" too
            raise AcclaimError(path, i + 1, f"'{key.title()}:' expected")
        try:
            vals[key] = float(value) if key == "frame time" else int(value)
        except ValueError:
            raise AcclaimError(path, i + 1, f"bad {key} value {value.strip()!r}") from None
        where[key] = i + 1
        i += 1
    if vals["frames"] < 0:
        raise AcclaimError(path, i - 1, "negative frame count")
    if not (np.isfinite(vals["frame time"]) and vals["frame time"] > 0):
        raise AcclaimError(path, i, "Frame Time must be a positive number")
    if not 1.0 / MAX_FPS <= vals["frame time"] <= 1.0 / MIN_FPS:
        raise AcclaimError(path, i, f"Frame Time {vals['frame time']:g} s is {1.0 / vals['frame time']:.3g} frames/s, "
                           f"outside {MIN_FPS:g}-{MAX_FPS:g}")
    return vals["frames"], vals["frame time"], i, where["frames"]


def _line_token_counts(block):
    """Values on each line of ``block`` (bytes), vectorised: token starts counted per line (memory:
    a few bytes per byte of the block, one integer per value and per line)."""
    b = np.frombuffer(block, dtype=np.uint8)
    space = (b == 32) | (b == 9) | (b == 10) | (b == 11) | (b == 12)
    starts = np.flatnonzero(~space[1:] & space[:-1]) + 1
    if len(b) and not space[0]:
        starts = np.concatenate([[0], starts])
    newlines = np.flatnonzero(b == 10)
    return np.bincount(np.searchsorted(newlines, starts), minlength=len(newlines) + 1)


def _parse_motion(lines, first, frames, channels, path, keep_complete):
    body = lines[first:]
    while body and not body[-1].strip():
        body = body[:-1]
    block = b"\n".join(body)
    counts = _line_token_counts(block) if block else np.zeros(0, np.int64)
    rows = np.nonzero(counts)[0]  # lines holding values (blank lines are skipped)
    line_no = first + 1 + rows  # 1-based file lines
    counts = counts[rows]
    bad = np.nonzero(counts != channels)[0]
    complete = True
    if len(bad):
        k = bad[0]
        last = k == len(rows) - 1 and counts[k] < channels
        if not last:
            raise AcclaimError(path, int(line_no[k]), f"frame {k + 1} has {counts[k]} values, "
                                                       f"the hierarchy has {channels} channels")
        if not keep_complete:
            raise AcclaimError(path, int(line_no[k]), f"truncated file: frame {k + 1} has {counts[k]} of "
                                                       f"{channels} values; the last complete frame is {k}"
                                                       + (f" (line {int(line_no[k - 1])})" if k else ""))
        complete = False
        rows, line_no, counts = rows[:k], line_no[:k], counts[:k]
        body_end = int(line_no[-1]) - first if len(line_no) else 0
        block = b"\n".join(lines[first:first + body_end])
    if len(rows) == 0:
        if frames == 0:
            return np.zeros((0, channels)), True
        raise AcclaimError(path, first, "no complete frame in the file")
    try:
        values = np.array(block.split(), dtype=np.float64)
    except ValueError:
        values = None
    if values is None:  # error path only: find the first token that is not a number
        for k, ln in enumerate(line_no):
            for w in lines[ln - 1].split():
                try:
                    float(w)
                except ValueError:
                    raise AcclaimError(path, int(ln), f"frame {k + 1}: not a number {w.decode('latin-1')!r}") from None
    motion = values.reshape(len(rows), channels)
    finite = np.isfinite(motion)
    if not finite.all():
        k = int(np.nonzero(~finite.all(axis=1))[0][0])
        raise AcclaimError(path, int(line_no[k]), f"frame {k + 1}: NaN or infinite value")
    big = np.abs(motion) > MAX_VALUE
    if big.any():
        k = int(np.nonzero(big.any(axis=1))[0][0])
        raise AcclaimError(path, int(line_no[k]), f"frame {k + 1}: value out of range (more than {MAX_VALUE:g})")
    return motion, complete


# --- forward kinematics -------------------------------------------------------------------------

def local_transforms(bvh):
    """Per joint and frame the local rotation matrices (F, J, 3, 3) and translations (F, J, 3) in
    file units: translations are the OFFSET, with position channels replacing its components."""
    frames, cols = bvh.frame_count, bvh.columns()
    n = len(bvh.joints)
    rot = np.broadcast_to(np.eye(3), (frames, n, 3, 3)).copy()
    trans = np.empty((frames, n, 3))
    groups = {}
    for j, joint in enumerate(bvh.joints):
        trans[:, j] = joint.offset
        rcols = []
        for k, c in enumerate(joint.channels):
            c = c.lower()
            if c.endswith("position"):
                trans[:, j, "xyz".index(c[0])] = bvh.motion[:, cols[j] + k]
            else:
                rcols.append(cols[j] + k)
        if rcols:
            groups.setdefault(joint.rotation_order, []).append((j, rcols))
    for order, items in groups.items():
        idx = [j for j, _ in items]
        angles = np.radians(np.stack([bvh.motion[:, c] for _, c in items], axis=1))  # (F, G, k)
        # intrinsic order "ZXY" (R = Rz Rx Ry) = fixed axes applied Y, X, Z: reverse for euler_matrix
        rot[:, idx] = euler_matrix(angles[..., ::-1], order[::-1])
    return rot, trans


def forward_kinematics(bvh):
    """World rotation matrices (F, J, 3, 3) and joint heads (F, J, 3) in file units and axes; one
    vectorised pass over frames per joint."""
    rot, trans = local_transforms(bvh)
    world = np.empty_like(rot)
    heads = np.empty_like(trans)
    for j, joint in enumerate(bvh.joints):
        p = joint.parent
        if p < 0:
            world[:, j], heads[:, j] = rot[:, j], trans[:, j]
        else:
            world[:, j] = world[:, p] @ rot[:, j]
            heads[:, j] = heads[:, p] + np.einsum("fab,fb->fa", world[:, p], trans[:, j])
    return world, heads


def end_points(bvh, world, heads, estimated=None):
    """Per joint the world position of its End Site (NaN where it has none), (F, J, 3);
    ``estimated`` {joint index: end offset (3,)} stands in for the End Site of joints without one."""
    out = np.full(heads.shape, np.nan)
    estimated = estimated or {}
    for j, joint in enumerate(bvh.joints):
        end = joint.end_site if joint.end_site is not None else estimated.get(j)
        if end is not None:
            out[:, j] = heads[:, j] + np.einsum("fab,b->fa", world[:, j], end)
    return out
