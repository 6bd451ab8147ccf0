"""Acclaim skeleton files (.asf): units, root, bones and hierarchy as plain arrays."""

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import AcclaimError
from .textfile import decode, read_bytes, text_lines

DOF_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz", "l")
INCH = 0.0254
# ``:units length <word>``: meters per file unit
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": INCH}
_SPELLED = {"meter": "m", "metre": "m", "centimeter": "cm", "centimetre": "cm", "millimeter": "mm",
            "millimetre": "mm", "inch": "in", "inche": "in"}  # also with a plural s
MASS_UNITS = ("kg", "g", "lb")
MAX_ASF_BYTES = 16 * 2**20  # CMU skeletons are about 10 KB
MAX_VALUE = 1e6  # largest magnitude of a length, position or angle (CMU values stay below 1e3)
UNIT_RANGE = (1e-6, 1e6)  # the ``length`` and ``mass`` units (CMU: 0.45 and 1)
MAX_NAME_BYTES = 63  # Blender's bone names are at most 63 bytes of UTF-8
MAX_BONES = 10_000  # CMU skeletons have 30 bones; more than this is not a body


@dataclass
class Bone:
    """One ASF bone; ``direction`` and ``axis`` are in world coordinates of the rest pose."""

    name: str
    id: int = 0
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))  # radians
    axis_order: str = "XYZ"
    dof: tuple = ()
    limits: list = field(default_factory=list)  # (lo, hi) per dof, radians for rotations
    bodymass: float | None = None
    cofmass: float | None = None
    parent: str = "root"
    line: int = 0


@dataclass
class Skeleton:
    """A parsed ASF: ``bones`` are ordered parents before children."""

    name: str = ""
    namespace: str = ""
    version: str = ""
    mass: float = 1.0
    length: float = 1.0
    length_unit: str = ""  # a unit word (``m``, ``cm``, ``mm``, ``in``) when :units gives one
    mass_unit: str = ""
    angle: str = "deg"
    documentation: str = ""
    documentation_lines: list = field(default_factory=list)  # (line number, text)
    root_order: tuple = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis: str = "XYZ"
    root_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    root_orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))  # radians
    bones: list = field(default_factory=list)
    path: str = ""
    warnings: list = field(default_factory=list)  # "path:line: reason" of things read past
    left_out: dict = field(default_factory=dict)  # bone -> dof of bones the hierarchy leaves out

    @property
    def bone_names(self):
        return [b.name for b in self.bones]

    def bone(self, name):
        for b in self.bones:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def meters_per_unit(self):
        """Meters per file unit as the file declares it: a unit word (``length m``) as written,
        a number by the CMU convention (``length 0.45``: one unit is 1/0.45 inch)."""
        if self.length_unit:
            return LENGTH_UNITS[self.length_unit]
        return INCH / self.length

    @property
    def units_text(self):
        """The :units length as written, for messages."""
        return f"length {self.length_unit or format(self.length, 'g')}"

    @property
    def subject(self):
        import os
        return os.path.splitext(os.path.basename(self.path))[0] if self.path else self.name


def _floats(tokens, n, path, line, what):
    if len(tokens) < n:
        raise AcclaimError(path, line, f"{what} needs {n} numbers, found {len(tokens)}")
    try:
        values = np.array([float(t) for t in tokens[:n]])
    except ValueError:
        bad = next(t for t in tokens[:n] if not _is_float(t))
        raise AcclaimError(path, line, f"{what}: {bad!r} is not a number") from None
    if not np.all(np.isfinite(values)):
        raise AcclaimError(path, line, f"{what}: values must be finite, found {' '.join(tokens[:n])}")
    if np.any(np.abs(values) > MAX_VALUE):
        raise AcclaimError(path, line, f"{what}: {' '.join(tokens[:n])} is out of range (magnitude over {MAX_VALUE:g})")
    return values


def _is_float(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


def _limit_values(body, path, line):
    """The numbers of a limits line (``(-160.0 20.0)``, ``(-inf, inf)``, several pairs or none)."""
    values = []
    for t in body.replace("(", " ").replace(")", " ").replace(",", " ").split():
        tl = t.lower()
        if tl in ("inf", "+inf", "infinity"):
            values.append(np.inf)
        elif tl in ("-inf", "-infinity"):
            values.append(-np.inf)
        elif _is_float(t) and math.isfinite(float(t)):
            values.append(float(t))
        else:
            raise AcclaimError(path, line, f"limit {t!r} is not a number")
    return values


def _order(token, path, line):
    order = token.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise AcclaimError(path, line, f"rotation order {token!r} is not a permutation of XYZ")
    return order


def read_asf(path):
    """Read an ASF file; raises AcclaimError naming file, line and reason."""
    return parse_asf(read_bytes(path, MAX_ASF_BYTES, "an ASF file"), path)


MEMO_SIZE = 256  # skeletons read_asf_memo keeps (a CMU skeleton takes about 32 KB)
_memo = {}  # (path as given, resolved path, size, mtime_ns) -> Skeleton


def _memo_key(path):
    st = os.stat(path)
    return os.fspath(path), os.path.realpath(path), st.st_size, st.st_mtime_ns


def read_asf_memo(path):
    """:func:`read_asf`, remembered: a file read before in this process whose resolved path, size and
    mtime_ns are the same gives the same :class:`Skeleton` object again, so a library build parses
    each ASF once, not once per clip. Callers must not change the skeleton. A file that fails to read
    is not remembered: every call raises the reader's own error (file, line, reason) again."""
    try:
        key = _memo_key(path)
    except OSError:
        return read_asf(path)  # the reader says why it cannot be read
    skeleton = _memo.get(key)
    if skeleton is None:
        skeleton = read_asf(path)
        try:
            same = _memo_key(path) == key  # not changed while it was read
        except OSError:
            same = False
        if same:
            if len(_memo) >= MEMO_SIZE:
                _memo.clear()  # bounded; dict operations only, so threads and forked workers are safe
            _memo[key] = skeleton
    return skeleton


def parse_asf(data, path="<text>"):
    """Parse ASF text (bytes or str, CRLF or LF, any spacing, ``#`` comments; UTF-8 with or
    without BOM, else Latin-1 with a warning)."""
    if isinstance(data, bytes) and b"\0" in data[:4096]:
        raise AcclaimError(path, None, "binary data, not an ASF text file")
    text = decode(data, path)
    skel = Skeleton(path=str(path))
    angle_scale = np.pi / 180.0
    section = None
    bone = None
    bones = []
    hierarchy = []
    in_hierarchy_block = False
    last_dof_limits = 0
    docs = []
    seen_sections = set()
    lines = text_lines(text)
    for number, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        key = tokens[0].lower()
        if key.startswith(":"):
            section = key[1:]
            seen_sections.add(section)
            if section == "version":
                skel.version = tokens[1] if len(tokens) > 1 else ""
            elif section == "name":
                skel.name = " ".join(tokens[1:])
            elif section == "namespace":
                skel.namespace = " ".join(tokens[1:])
            elif section == "documentation" and len(tokens) > 1:  # ``:documentation fps:30``
                docs.append((number, raw.strip().split(None, 1)[1]))
            elif section == "units" and len(tokens) > 1:  # ``:units mass kg length m``
                _units(skel, tokens[1:], path, number)
                angle_scale = 1.0 if skel.angle == "rad" else np.pi / 180.0
            continue
        if section is None:
            raise AcclaimError(path, number, f"text before the first section: {line[:40]!r}")
        if section == "units":
            _units(skel, tokens, path, number)
            angle_scale = 1.0 if skel.angle == "rad" else np.pi / 180.0
        elif section == "documentation":
            docs.append((number, raw.strip()))
        elif section == "root":
            if key == "order":
                order = tuple(t.lower() for t in tokens[1:])
                bad = [t for t in order if t not in DOF_NAMES[:6]]
                if bad or len(set(order)) != len(order):
                    raise AcclaimError(path, number, f"root order has unknown or repeated channels: {' '.join(tokens[1:])}")
                skel.root_order = order
            elif key == "axis":
                skel.root_axis = _order(tokens[1] if len(tokens) > 1 else "", path, number)
            elif key == "position":
                skel.root_position = _floats(tokens[1:], 3, path, number, "root position")
            elif key == "orientation":
                skel.root_orientation = _floats(tokens[1:], 3, path, number, "root orientation") * angle_scale
            else:
                raise AcclaimError(path, number, f"unknown root entry {tokens[0]!r}")
        elif section == "bonedata":
            if key == "begin":
                if len(bones) >= MAX_BONES:
                    raise AcclaimError(path, number, f"more than {MAX_BONES} bones: not a skeleton this "
                                                     "program reads")
                bone = Bone(name="", line=number)
                last_dof_limits = 0
            elif key == "end":
                if bone is None:
                    raise AcclaimError(path, number, "'end' without 'begin'")
                if not bone.name:
                    raise AcclaimError(path, bone.line, "bone has no name")
                if bone.dof and bone.limits and len(bone.limits) != len(bone.dof):
                    raise AcclaimError(path, number, f"bone {bone.name!r} has {len(bone.dof)} dof but {len(bone.limits)} limits")
                norm = np.linalg.norm(bone.direction)
                if norm > 0:
                    bone.direction = bone.direction / norm
                bones.append(bone)
                bone = None
            elif bone is None:
                raise AcclaimError(path, number, f"{tokens[0]!r} outside a begin/end bone block")
            elif key == "id":
                try:
                    bone.id = int(float(tokens[1]))
                except (IndexError, ValueError, OverflowError):
                    raise AcclaimError(path, number, "bone id must be a whole number") from None
            elif key == "name":
                if len(tokens) < 2:
                    raise AcclaimError(path, number, "bone name is missing")
                bone.name = tokens[1]
                if len(bone.name.encode("utf-8")) > MAX_NAME_BYTES:
                    raise AcclaimError(path, number, f"bone name {bone.name[:20]!r}... is "
                                                     f"{len(bone.name.encode('utf-8'))} bytes; Blender allows "
                                                     f"{MAX_NAME_BYTES}")
            elif key == "direction":
                bone.direction = _floats(tokens[1:], 3, path, number, "direction")
            elif key == "length":
                bone.length = float(_floats(tokens[1:], 1, path, number, "length")[0])
                if bone.length < 0:
                    raise AcclaimError(path, number, "bone length must not be negative")
            elif key == "axis":
                bone.axis = _floats(tokens[1:], 3, path, number, "axis") * angle_scale
                bone.axis_order = _order(tokens[4] if len(tokens) > 4 else "XYZ", path, number)
            elif key == "dof":
                dof = tuple(t.lower() for t in tokens[1:])
                bad = [t for t in dof if t not in DOF_NAMES]
                if bad or len(set(dof)) != len(dof):
                    raise AcclaimError(path, number, f"unknown or repeated dof {' '.join(bad) or ' '.join(dof)}")
                bone.dof = dof
            elif key == "limits" or key.startswith("("):
                body = line[len("limits"):] if key == "limits" else line
                values = _limit_values(body, path, number)
                if len(values) % 2 or (not values and key != "limits"):
                    raise AcclaimError(path, number, "a limit needs two numbers: (min max)")
                # one pair a line (CMU), several on one line, or a bare ``limits`` line
                # followed by the pairs: each pair is the next dof's
                for lo, hi in zip(values[::2], values[1::2]):
                    if last_dof_limits >= max(len(bone.dof), 1):
                        raise AcclaimError(path, number, f"bone {bone.name!r} has more limits than dof")
                    dof_name = bone.dof[last_dof_limits] if bone.dof else "rx"
                    scale = angle_scale if dof_name.startswith("r") else 1.0
                    bone.limits.append((lo * scale, hi * scale))
                    last_dof_limits += 1
            elif key == "bodymass":
                bone.bodymass = float(_floats(tokens[1:], 1, path, number, "bodymass")[0])
            elif key == "cofmass":
                bone.cofmass = float(_floats(tokens[1:], 1, path, number, "cofmass")[0])
            else:
                raise AcclaimError(path, number, f"unknown bone entry {tokens[0]!r}")
        elif section == "hierarchy":
            if key == "begin":
                in_hierarchy_block = True
            elif key == "end":
                in_hierarchy_block = False
            elif in_hierarchy_block:
                hierarchy.append((number, tokens))
            else:
                raise AcclaimError(path, number, "hierarchy entry outside begin/end")
        # :skin, :namespace and sections of other tools carry nothing the skeleton needs
    if not lines or "bonedata" not in seen_sections and "root" not in seen_sections:
        raise AcclaimError(path, None, "no :root or :bonedata section: not an ASF skeleton")
    if bone is not None:
        raise AcclaimError(path, bone.line, f"bone block {bone.name!r} has no 'end' (file cut short?)")
    skel.documentation = "\n".join(text for _, text in docs)
    skel.documentation_lines = docs
    by_name = {}
    for b in bones:
        if b.name in by_name or b.name == "root":
            raise AcclaimError(path, b.line, f"bone name {b.name!r} is used twice")
        by_name[b.name] = b
    parents = {}
    for number, tokens in hierarchy:
        parent = tokens[0]
        if parent != "root" and parent not in by_name:
            raise AcclaimError(path, number, f"hierarchy names unknown bone {parent!r}")
        for child in tokens[1:]:
            if child not in by_name:
                raise AcclaimError(path, number, f"hierarchy names unknown bone {child!r}")
            if child in parents:
                raise AcclaimError(path, number, f"bone {child!r} has two parents")
            parents[child] = parent
    if hierarchy:
        bones = _connected(bones, parents, skel, path)
    for b in bones:
        b.parent = parents.get(b.name, "root")
    # order parents before children: by depth, file order within a depth (linear: a chain of
    # thousands of bones must not take rounds over every bone per level)
    depth = _depths(bones, path)
    ordered = sorted(bones, key=lambda b: depth[b.name])
    # stable: re-sort into file order where that already satisfies parents-first
    skel.bones = _parents_first(bones, ordered)
    return skel


def _depths(bones, path):
    """Bone name -> number of bones from the root down to it (children of the root: 1)."""
    parent = {b.name: b.parent for b in bones}
    line = {b.name: b.line for b in bones}
    depth = {"root": 0}
    for b in bones:
        chain, seen, name = [], set(), b.name
        while name not in depth:
            if name in seen or name not in parent:
                raise AcclaimError(path, line.get(b.name), f"bone {b.name!r} is part of a cycle in the hierarchy")
            chain.append(name)
            seen.add(name)
            name = parent[name]
        for name in reversed(chain):
            depth[name] = depth[parent[name]] + 1
    return depth


# angle units as some writers spell them out
ANGLE_WORDS = {"degree": "deg", "degrees": "deg", "radian": "rad", "radians": "rad"}


def _units(skel, tokens, path, line):
    """``mass``, ``length`` and ``angle`` entries (several may share a line): numbers, or unit
    words (``mass kg``, ``length m``/``cm``/``mm``/``in``, ``angle deg``/``rad``, also spelled out)."""
    if len(tokens) % 2:
        raise AcclaimError(path, line, f"units entry {tokens[-1]!r} has no value")
    for key, value in zip(tokens[::2], tokens[1::2]):
        key, word = key.lower(), value.lower()
        if key == "length" and word not in LENGTH_UNITS:
            word = _SPELLED.get(word[:-1] if word.endswith("s") else word, word)
        if key == "angle":
            word = ANGLE_WORDS.get(word, word)
            if word not in ("deg", "rad"):
                raise AcclaimError(path, line, f"angle unit must be deg or rad, found {value!r}")
            skel.angle = word
        elif key == "length" and word in LENGTH_UNITS:
            skel.length_unit, skel.length = word, 1.0
        elif key == "mass" and word in MASS_UNITS:
            skel.mass_unit, skel.mass = word, 1.0
        elif key in ("mass", "length"):
            if not _is_float(value):
                words = ", ".join(LENGTH_UNITS if key == "length" else MASS_UNITS)
                raise AcclaimError(path, line, f"{key} unit {value!r} is neither a number nor one of {words}")
            number = _floats([value], 1, path, line, key)[0]
            if not UNIT_RANGE[0] <= number <= UNIT_RANGE[1]:
                raise AcclaimError(path, line, f"{key} unit must be between {UNIT_RANGE[0]:g} and "
                                               f"{UNIT_RANGE[1]:g}, found {value}")
            setattr(skel, key, number)
            if key == "length":
                skel.length_unit = ""
        # other unit entries (time, ...) carry nothing the skeleton needs


def _connected(bones, parents, skel, path):
    """The bones the hierarchy connects to the root; each one it leaves out (listed in
    :bonedata only, or hanging from such a bone) is dropped with a warning naming it and its line.
    A loop of parents is an error."""
    by_name = {b.name: b for b in bones}
    reach = {}

    def connected(name):
        seen, walked = [], set()  # the set keeps a chain of thousands of bones linear
        while name != "root" and name not in reach:
            if name in walked:
                b = by_name[name]
                raise AcclaimError(path, b.line, f"bone {name!r} is part of a cycle in the hierarchy")
            seen.append(name)
            walked.add(name)
            name = parents.get(name)
            if name is None:
                break
        ok = name == "root" or (name is not None and reach[name])
        for n in seen:
            reach[n] = ok
        return ok

    kept = [b for b in bones if connected(b.name)]
    parent_names = set(parents.values())
    for b in bones:
        if not reach[b.name]:
            if b.name in parents:
                where = "hangs from a bone not connected to the root"
            elif b.name in parent_names:
                where = "is in :hierarchy only as a parent, not connected to the root"
            else:
                where = "is not in :hierarchy"
            skel.warnings.append(f"{path}:{b.line}: bone {b.name!r} is in :bonedata but {where}; "
                                 "it is left out (the other bones are imported)")
    skel.left_out = {b.name: b.dof for b in bones if not reach[b.name]}
    return kept


def _parents_first(file_order, fallback):
    seen = {"root"}
    for b in file_order:
        if b.parent not in seen:
            return fallback
        seen.add(b.name)
    return list(file_order)
