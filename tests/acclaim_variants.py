"""Rewrite real CMU ASF/AMC text into the forms other labs and tools write, with the text
operations and rotation maths done here independently of io_amc (scipy for rotations), so a
variant must give the original's joint positions.

Loaded by tests under the name ``motion_index_test_variants`` (see conftest.py)."""

import re

import numpy as np
from scipy.spatial.transform import Rotation

CMU_M = 0.0254 / 0.45  # metres per CMU unit (length 0.45)


def lines_of(text):
    return text.replace("\r\n", "\n").split("\n")


def bone_blocks(asf_text):
    """{bone name: {"dof": [...], "axis": [a, b, c], "order": "XYZ"}} read from the text."""
    out, current = {}, None
    for line in lines_of(asf_text):
        t = line.split()
        if not t:
            continue
        if t[0] == "begin":
            current = {"dof": [], "axis": [0.0, 0.0, 0.0], "order": "XYZ"}
        elif t[0] == "name" and current is not None:
            out[t[1]] = current
        elif t[0] == "dof" and current is not None:
            current["dof"] = [d.lower() for d in t[1:]]
        elif t[0] == "axis" and current is not None:
            current["axis"] = [float(v) for v in t[1:4]]
            current["order"] = t[4].upper()
        elif t[0] == "end":
            current = None
    return out


def amc_frames(amc_text):
    """(header lines, [(frame line, [(name, [values])])])."""
    header, frames = [], []
    for line in lines_of(amc_text):
        t = line.split()
        if not t:
            continue
        if len(t) == 1 and t[0].isdigit():
            frames.append((t[0], []))
        elif not frames:
            header.append(line.strip())
        else:
            frames[-1][1].append((t[0], [float(v) for v in t[1:]]))
    return header, frames


def write_amc(header, frames):
    out = list(header)
    for number, bones in frames:
        out.append(number)
        out += [" ".join([name] + [repr(float(v)) for v in values]) for name, values in bones]
    return "\n".join(out) + "\n"


def in_units(asf_text, amc_text, word, factor, mass="kg"):
    """The clip with every length (bones, root position, root translation) times ``factor`` and
    ``:units`` saying ``length <word>`` and ``mass <mass>``."""
    out, section = [], None
    for line in lines_of(asf_text):
        t = line.split()
        if t and t[0].startswith(":"):
            section = t[0]
        if section == ":units" and t and t[0] == "length":
            line = f"  length {word}"
        elif section == ":units" and t and t[0] == "mass":
            line = f"  mass {mass}"
        elif section == ":bonedata" and t and t[0] == "length":
            line = f"     length {float(t[1]) * factor!r}"
        elif section == ":root" and t and t[0] == "position":
            line = "   position " + " ".join(repr(float(v) * factor) for v in t[1:4])
        out.append(line)
    header, frames = amc_frames(amc_text)
    for _, bones in frames:
        for k, (name, values) in enumerate(bones):
            if name == "root":  # CMU root order TX TY TZ RX RY RZ
                bones[k] = (name, [v * factor for v in values[:3]] + values[3:])
    return "\n".join(out), write_amc(header, frames)


def pose_tool_style(asf_text):
    """Tabs for spaces, ``:documentation fps:30`` on its header line, children before parents: bone
    blocks in reverse order and hierarchy lines reversed."""
    out, hierarchy, blocks, section = [], [], [], None
    for line in lines_of(asf_text):
        t = line.split()
        if t and t[0].startswith(":"):
            if section == ":bonedata":
                out += [row for block in blocks[::-1] for row in block]
            section = t[0]
            if section == ":documentation":
                out.append(":documentation\tfps:30")
                continue
        if section == ":documentation":
            continue
        if section == ":bonedata" and t and t[0] != ":bonedata":
            if t[0] == "begin":
                blocks.append([])
            blocks[-1].append("\t".join(t))
            continue
        if section == ":hierarchy" and t and t[0] not in ("begin", "end", ":hierarchy"):
            hierarchy.append("\t" + "\t".join(t))
            continue
        if section == ":hierarchy" and t and t[0] == "end":
            out += hierarchy[::-1]
        out.append("\t".join(t) if t else "")
    return "\n".join(out)


def forced_3dof(asf_text, amc_text, junk=77.5, dofless=False):
    """What USC/CMU mocapPlayer writes with ``:FORCE-ALL-JOINTS-BE-3DOF`` (its ``interpolate`` tool
    calls ``enableAllRotationalDOFs``, which appends each missing rotation to a bone's dof list in
    x y z order, then ``writeAMCfile``): every bone with a dof, its own values then ``junk`` for each
    rotation it lacks (which must be ignored). ``dofless`` also writes bones without a dof."""
    blocks = bone_blocks(asf_text)
    header, frames = amc_frames(amc_text)
    header = [h for h in header if h.upper() != ":DEGREES"] + [":FORCE-ALL-JOINTS-BE-3DOF", ":DEGREES"]
    for k, (number, bones) in enumerate(frames):
        have = dict(bones)
        new = [("root", have["root"])]
        for name, block in blocks.items():
            if block["dof"]:
                missing = [a for a in ("rx", "ry", "rz") if a not in block["dof"]]
                new.append((name, list(have[name]) + [junk] * len(missing)))
            elif dofless:
                new.append((name, [junk] * 3))
        frames[k] = (number, new)
    return write_amc(header, frames)


def with_orphan(asf_text, amc_text, children=False):
    """An extra bone in :bonedata that :hierarchy leaves out (with ``children``: a second one that
    hangs from it), with AMC values of its own. Returns (asf, amc, [1-based begin lines])."""
    extra = ["  begin", "     id 99", "     name extra", "     direction 0 1 0", "     length 3",
             "     axis 0 0 0  XYZ", "    dof rx ry", "  end"]
    if children:
        extra += ["  begin", "     id 100", "     name extra2", "     direction 1 0 0", "     length 2",
                  "     axis 0 0 0  XYZ", "    dof rz", "  end"]
    out = []
    for line in lines_of(asf_text):
        if line.strip() == ":hierarchy":
            out += extra
        out.append(line)
        if children and line.strip() == "begin" and out[-2].strip() == ":hierarchy":
            out.append("    extra extra2")
    begins = [i + 1 for i, line in enumerate(out) if line.strip() == "name extra" or line.strip() == "name extra2"]
    header, frames = amc_frames(amc_text)
    for _, bones in frames:
        bones.insert(1, ("extra", [12.0, -4.0]))
        if children:
            bones.insert(2, ("extra2", [30.0]))
    return "\n".join(out), write_amc(header, frames), [b - 2 for b in begins]  # the 'begin' lines


def endorphin_style(asf_text, amc_text, seed=3):
    """NaturalMotion endorphin style: ``length 0.01`` with lengths in metres, lowercase ``order`` and
    axis orders, non-zero axes (root orientation too) with the AMC angles recomputed so the world
    rotations stay the same (three-dof bones, some with dof order rz rx ry), a zero-length ``_dum``
    bone between hip and femur and a ``_dum`` end bone on the head."""
    rng = np.random.default_rng(seed)
    blocks = bone_blocks(asf_text)
    new_axis, new_dof = {}, {}
    for i, (name, b) in enumerate(blocks.items()):
        if sorted(b["dof"]) == ["rx", "ry", "rz"]:
            new_axis[name] = rng.uniform(-60, 60, 3)
            new_dof[name] = ["rz", "rx", "ry"] if i % 2 else ["rx", "ry", "rz"]
    root_orientation = np.array([10.0, -20.0, 30.0])
    out, section, bone = [], None, None
    for line in lines_of(asf_text):
        t = line.split()
        if t and t[0].startswith(":"):
            section = t[0]
        if section == ":units" and t and t[0] == "length":
            line = "  length 0.01"
        elif section == ":root" and t and t[0] == "order":
            line = "   order " + " ".join(x.lower() for x in t[1:])
        elif section == ":root" and t and t[0] == "axis":
            line = "   axis xyz"
        elif section == ":root" and t and t[0] == "orientation":
            line = "   orientation " + " ".join(repr(v) for v in root_orientation)
        elif section == ":bonedata" and t:
            if t[0] == "name":
                bone = t[1]
            elif t[0] == "length":
                line = f"     length {float(t[1]) * CMU_M!r}"
            elif t[0] == "axis" and bone in new_axis:
                line = "     axis " + " ".join(repr(float(v)) for v in new_axis[bone]) + " xyz"
            elif t[0] == "axis":
                line = line.replace("XYZ", "xyz")
            elif t[0] == "dof" and bone in new_dof:
                line = "    dof " + " ".join(new_dof[bone])
        if line.strip() == ":hierarchy":
            out += ["  begin", "     id 50", "     name lfemur_dum", "     direction 0.34202 -0.939693 0",
                    "     length 0", "     axis 5 -7 11 xyz", "  end",
                    "  begin", "     id 51", "     name head_dum", "     direction 0 1 0", "     length 0.1",
                    "     axis 0 0 0 xyz", "  end"]
        if section == ":hierarchy" and t == ["lhipjoint", "lfemur"]:
            line = "    lhipjoint lfemur_dum\n    lfemur_dum lfemur\n    head head_dum"
        out.append(line)
    header, frames = amc_frames(amc_text)
    # recompute the angles of every changed bone over all frames at once
    series = {}
    for _, bones in frames:
        for name, values in bones:
            series.setdefault(name, []).append(values)
    changed = {}
    c_root_new = Rotation.from_euler("xyz", root_orientation, degrees=True)
    for name, rows in series.items():
        rows = np.array(rows)
        if name == "root":
            m = Rotation.from_euler("xyz", rows[:, 3:6], degrees=True)  # C_old = identity
            m_new = c_root_new.inv() * m * c_root_new
            changed[name] = np.hstack([rows[:, :3] * CMU_M, m_new.as_euler("xyz", degrees=True)])
        elif name in new_axis:
            b = blocks[name]
            c_old = Rotation.from_euler(b["order"].lower(), b["axis"], degrees=True)
            c_new = Rotation.from_euler("xyz", new_axis[name], degrees=True)
            m = Rotation.from_euler("".join(d[1] for d in b["dof"]), rows, degrees=True)
            m_new = c_new.inv() * c_old * m * c_old.inv() * c_new
            changed[name] = m_new.as_euler("".join(d[1] for d in new_dof[name]), degrees=True)
    counters = {name: 0 for name in changed}
    for _, bones in frames:
        for k, (name, values) in enumerate(bones):
            if name in changed:
                bones[k] = (name, list(changed[name][counters[name]]))
                counters[name] += 1
    return "\n".join(out), write_amc(header, frames)


def cmu_text(cmu, clip):
    subject = clip.split("_")[0]
    folder = cmu / "asfamc" / subject
    return ((folder / f"{subject}.asf").read_text(encoding="latin-1"),
            (folder / f"{clip}.amc").read_text(encoding="latin-1"))


def positions_by_name(clip, scale=None):
    """{joint name: (F, 3) positions in metres (Blender axes)}."""
    pos = clip.positions(scale)
    return {name: pos[:, j] for j, name in enumerate(clip.joint_names)}


def max_difference(a, b, names=None):
    names = names or [n for n in a if n in b]
    return max(float(np.abs(a[n] - b[n]).max()) for n in names)


HDM_ACTORS = {"bd": ("35", "35_01"), "bk": ("07", "07_10"), "dg": ("09", "09_06"),
              "mm": ("02", "02_02"), "tr": ("05", "05_01")}


def hdm05_folder(cmu, folder, fps_suffix="120", decoy=True, amc_sub=None):
    """HDM05 layout: ``HDM_<actor>.asf`` of five actors in one folder (CMU subjects standing in)
    with ``HDM_<actor>_01-01_01_<fps>.amc`` beside them (or in ``amc_sub``), plus a decoy
    ``HDM.asf``. Returns {amc path: original CMU clip id}."""
    folder.mkdir(parents=True, exist_ok=True)
    motions = folder / amc_sub if amc_sub else folder
    motions.mkdir(parents=True, exist_ok=True)
    out = {}
    for actor, (subject, clip) in HDM_ACTORS.items():
        asf, amc = cmu_text(cmu, clip)
        (folder / f"HDM_{actor}.asf").write_text(asf, encoding="latin-1")
        path = motions / f"HDM_{actor}_01-01_01_{fps_suffix}.amc"
        path.write_text(amc, encoding="latin-1")
        out[path] = clip
    if decoy:
        (folder / "HDM.asf").write_text(cmu_text(cmu, "16_15")[0], encoding="latin-1")
    return out


def rewrite(pattern, repl, text, count=1):
    new, n = re.subn(pattern, repl, text, count=count)
    assert n == count, pattern
    return new
