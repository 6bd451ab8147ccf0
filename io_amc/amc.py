"""Acclaim motion files (.amc): per-frame dof values as one array per bone."""

from dataclasses import dataclass, field

import numpy as np

from .errors import AcclaimError
from .textfile import decode, read_bytes, text_lines

MAX_AMC_BYTES = 128 * 2**20  # ~30 minutes at 120 frames/s; the largest CMU clip is 4 MB
MAX_FRAME = 10**9  # frame numbers above this are refused (they overflow int64 arithmetic downstream)
MAX_VALUE = 1e6  # largest magnitude of a dof value (CMU values stay below 1e4)


@dataclass
class Motion:
    """Raw AMC values. ``channels[name]`` is frames x dof in the skeleton's dof order,
    angles already in radians; ``frames`` the file's frame numbers."""

    channels: dict = field(default_factory=dict)
    frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    path: str = ""
    complete: bool = True  # False when trailing incomplete frames were dropped
    dropped_reason: str = ""

    @property
    def frame_count(self):
        return int(len(self.frames))


ROTATIONS = ("rx", "ry", "rz")


def _forced(dof):
    """A bone's values under ``:FORCE-ALL-JOINTS-BE-3DOF`` (USC/CMU mocapPlayer, whose reader calls
    ``enableAllRotationalDOFs``): its own dof in order, then each missing rotation, x y z order."""
    return tuple(dof) + tuple(r for r in ROTATIONS if r not in dof)


def _expected(skeleton, forced=False):
    """Bone name -> the values on its AMC line, for the lines every frame must have: the root (its
    order) and every bone with a dof (forced: its dof with the missing rotations appended)."""
    exp = {"root": tuple(skeleton.root_order)}
    for b in skeleton.bones:
        if b.dof:
            exp[b.name] = _forced(b.dof) if forced else tuple(b.dof)
    return exp


def _optional(skeleton, forced=False):
    """Bone name -> values of lines a frame may have and that are read past: bones without a dof
    (a bare name, or three values when forced) and bones the skeleton left out (``left_out``)."""
    optional = {b.name: ROTATIONS if forced else () for b in skeleton.bones if not b.dof}
    for name, dof in getattr(skeleton, "left_out", {}).items():
        optional[name] = _forced(dof) if forced and dof else tuple(dof)
    return optional


def _unforce(motion, skeleton):
    """Forced lines -> each bone's own dof columns: the appended rotations, which the bone has no
    dof for, are dropped."""
    for b in skeleton.bones:
        values = motion.channels.get(b.name)
        if values is not None:
            motion.channels[b.name] = np.ascontiguousarray(values[:, :len(b.dof)])


def read_amc(path, skeleton, keep_complete=False, max_bytes=MAX_AMC_BYTES):
    """Read an AMC file against its skeleton.

    A file that ends inside a frame is rejected with an error naming the last complete frame;
    ``keep_complete=True`` keeps the complete frames instead (``Motion.complete`` is then False).
    Frame numbers must be consecutive: a gap is rejected with its line rather than read as
    contiguous time (which would silently speed the motion up).
    """
    return parse_amc(read_bytes(path, max_bytes, "an AMC file"), skeleton, path, keep_complete)


def parse_amc(data, skeleton, path="<text>", keep_complete=False):
    """Parse AMC text (bytes or str). Vectorised for the regular CMU layout, with an exact
    line-by-line pass that finds the first bad line whenever the fast pass cannot."""
    if isinstance(data, bytes) and b"\0" in data[:65536]:
        raise AcclaimError(path, None, "binary data, not an AMC text file")
    text = decode(data, path)
    lines = text_lines(text)
    # header
    degrees = skeleton.angle == "deg"
    forced = False
    first = None
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.startswith(":"):
            word = s.split()[0].upper()
            if word == ":DEGREES":
                degrees = True
            elif word == ":RADIANS":
                degrees = False
            elif word == ":FULLY-SPECIFIED":
                pass
            elif word == ":FORCE-ALL-JOINTS-BE-3DOF":  # USC/CMU mocapPlayer: 3 rotations on every bone
                forced = True
            else:
                raise AcclaimError(path, i + 1, f"unknown header keyword {s.split()[0]!r}")
            continue
        first = i
        break
    if first is None:
        raise AcclaimError(path, None, "no frames: the file is empty or has only a header")
    expected, optional = _expected(skeleton, forced), _optional(skeleton, forced)
    rows, numbers = _content_lines(lines, first)
    motion = _parse_fast(rows, expected, optional)
    if motion is None:
        motion = _parse_exact(rows, numbers, expected, path, keep_complete, optional)
    motion.path = str(path)
    if forced:
        _unforce(motion, skeleton)
    if degrees:
        scale = np.pi / 180.0
        dof_of = {"root": tuple(skeleton.root_order), **{b.name: b.dof for b in skeleton.bones}}
        for name, dofs in dof_of.items():
            if name in motion.channels:
                arr = motion.channels[name]
                rot = [j for j, d in enumerate(dofs) if d.startswith("r")]
                arr[:, rot] *= scale
    return motion


def _content_lines(lines, first):
    """Lines from ``first`` on without comments and blanks, with their 1-based line numbers."""
    body = lines[first:]
    if "".join(body).find("#") < 0 and "" not in body:
        return body, range(first + 1, first + 1 + len(body))  # the usual case: nothing to drop
    rows, numbers = [], []
    for i, line in enumerate(body, start=first + 1):
        if "#" in line:
            line = line.split("#", 1)[0]
        line = line.strip()
        if line:
            rows.append(line)
            numbers.append(i)
    return rows, numbers


def _parse_fast(body, expected, optional=None):
    """Regular layout: a frame number line then the same bone lines in the same order.
    Returns None whenever the file is not exactly that, so the exact pass can say why."""
    optional = optional or {}
    widths = {**optional, **expected}
    block = next((k for k in range(1, min(len(body), len(widths) + 2)) if body[k].strip().isdigit()),
                 len(body))
    n_bones = block - 1
    if not body or len(body) % block:
        return None
    heads = body[::block]
    try:
        frames = np.array(heads, dtype=np.int64)
    except (ValueError, OverflowError):
        return None
    order = [body[1 + k].split(None, 1)[0] if body[1 + k].split() else "" for k in range(n_bones)]
    if len(set(order)) != len(order) or not set(expected) <= set(order) <= set(widths):
        return None
    n_frames = len(heads)
    columns = {}
    for k, name in enumerate(order):
        ndof = len(widths[name])
        tokens = " ".join(body[1 + k::block]).split()
        if len(tokens) != n_frames * (ndof + 1) or tokens[::ndof + 1].count(name) != n_frames:
            return None
        del tokens[::ndof + 1]
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            return None
        if not np.all(np.abs(values) <= MAX_VALUE):  # also False for NaN
            return None
        if name in expected:
            columns[name] = values.reshape(n_frames, ndof)
    if np.any(np.diff(frames) != 1) or frames.min() < 0 or frames.max() > MAX_FRAME:
        return None
    return Motion(channels=columns, frames=frames)


def _parse_exact(body, numbers, expected, path, keep_complete, optional=None):
    """Line by line: the reference for the fast pass and the source of precise errors."""
    optional = optional or {}
    widths = {**optional, **expected}
    frames = []
    values = {name: [] for name in expected}
    current = None  # (frame number, line, dict)
    complete_frames = []

    def close(frame, at_line, final=False):
        number, line, got = frame
        missing = [n for n in expected if n not in got]
        if missing:
            return f"frame {number} (line {line}) lacks {', '.join(missing[:5])}{'...' if len(missing) > 5 else ''}"
        return None

    def last_complete():
        return f"the last complete frame is {complete_frames[-1]}" if complete_frames else "no frame is complete"

    for i, s in enumerate(body):
        number = numbers[i]
        tokens = s.split()
        if not tokens:  # a line of spaces only
            continue
        if len(tokens) == 1 and tokens[0] not in widths:
            if not _is_frame_number(tokens[0]):
                raise AcclaimError(path, number, f"{tokens[0][:40]!r} is not a frame number (digits 0-9)")
            if current is not None:
                problem = close(current, number)
                if problem:
                    raise AcclaimError(path, current[1], problem)
                complete_frames.append(current[0])
            n = int(tokens[0])
            if n > MAX_FRAME:
                raise AcclaimError(path, number, f"frame number {tokens[0][:30]} is too large (over {MAX_FRAME})")
            if complete_frames and n <= complete_frames[-1]:
                raise AcclaimError(path, number, f"frame number {n} does not follow frame {complete_frames[-1]}")
            if complete_frames and n != complete_frames[-1] + 1:
                first, last = complete_frames[-1] + 1, n - 1
                gap = f"frame {first} is" if first == last else f"frames {first}-{last} are"
                raise AcclaimError(path, number, f"frame number {n} follows frame {complete_frames[-1]}: {gap} "
                                                 "missing (frame numbers must be consecutive)")
            current = (n, number, {})
            continue
        if current is None:
            raise AcclaimError(path, number, f"expected a frame number, found {s[:40]!r}")
        name = tokens[0]
        if name not in widths:
            raise AcclaimError(path, number, f"unknown bone {name!r} (not in the skeleton)")
        if name in current[2]:
            raise AcclaimError(path, number, f"bone {name!r} appears twice in frame {current[0]}")
        want = len(widths[name])
        is_last_line = i == len(body) - 1
        if len(tokens) - 1 != want:
            if is_last_line and len(tokens) - 1 < want:
                current[2]["__cut__"] = True
                break
            raise AcclaimError(path, number, f"bone {name!r} needs {want} values, found {len(tokens) - 1}")
        try:
            row = [float(t) for t in tokens[1:]]
        except ValueError:
            bad = next(t for t in tokens[1:] if not _is_number(t))
            raise AcclaimError(path, number, f"{bad!r} is not a number (bone {name!r})") from None
        if not all(np.isfinite(row)):
            raise AcclaimError(path, number, f"bone {name!r} has a non-finite value: {' '.join(tokens[1:])}")
        if max(map(abs, row), default=0.0) > MAX_VALUE:
            raise AcclaimError(path, number, f"bone {name!r} has a value out of range (magnitude over "
                                             f"{MAX_VALUE:g}): {' '.join(tokens[1:])}")
        current[2][name] = row
    if current is not None:
        got = current[2]
        cut = got.pop("__cut__", False)
        missing = [n for n in expected if n not in got]
        if missing or cut:
            what = f"the file ends inside frame {current[0]} (line {current[1]})"
            if not keep_complete:
                raise AcclaimError(path, numbers[-1] if len(numbers) else None, f"{what}: truncated file; {last_complete()}")
        else:
            complete_frames.append(current[0])
    # second pass over complete frames only: collect values (kept simple, exact)
    keep = set(complete_frames)
    if not keep:
        raise AcclaimError(path, numbers[-1] if len(numbers) else None, "no complete frame in the file")
    frame = None
    for raw in body:
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) == 1 and _is_frame_number(tokens[0]):
            frame = int(tokens[0])
            if frame in keep:
                frames.append(frame)
            continue
        if frame in keep and tokens[0] in values:
            values[tokens[0]].append([float(t) for t in tokens[1:]])
    channels = {n: np.array(v, dtype=np.float64).reshape(len(frames), len(expected[n])) for n, v in values.items()}
    dropped = not (current is None or current[0] in keep)
    return Motion(channels=channels, frames=np.array(frames, dtype=np.int64), complete=not dropped,
                  dropped_reason=f"frame {current[0]} is incomplete and was dropped" if dropped else "")


def _is_frame_number(t):
    return t.isascii() and t.isdigit()


def _is_number(t):
    try:
        float(t)
        return True
    except ValueError:
        return False
