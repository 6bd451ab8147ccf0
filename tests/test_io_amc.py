"""io_amc against independent references: the files' own structure, a line-by-line parse,
rigid-body invariants of forward kinematics and textbook rotation formulas."""

import glob
import os

import numpy as np
import pytest

from motion_index.io_amc import (AcclaimError, find_asf, load_clip, parse_amc, parse_asf,
                                 read_amc, read_asf)
from motion_index.io_amc.amc import _parse_exact
from motion_index.io_amc.resample import resample, sample_times
from motion_index.io_amc.rotations import (euler_matrix, euler_quat, matrix_to_quat, quat_angle, quat_multiply,
                                           quat_to_matrix, slerp)


def test_every_shared_asf_parses(cmu):
    for path in sorted(glob.glob(str(cmu / "asfamc" / "*" / "*.asf"))):
        skel = read_asf(path)
        names = skel.bone_names
        assert len(names) == len(set(names)) >= 29
        # the file's hierarchy lines, read here independently, give the same parents
        text = open(path, encoding="latin-1").read()
        block = text.split(":hierarchy")[1].split("begin")[1].split("end")[0]
        for line in block.strip().splitlines():
            parent, *children = line.split()
            for child in children:
                assert skel.bone(child).parent == parent
        order = {n: i for i, n in enumerate(names)}
        for b in skel.bones:
            assert b.parent == "root" or order[b.parent] < order[b.name]
        assert np.allclose([np.linalg.norm(b.direction) for b in skel.bones], 1.0)
        assert skel.meters_per_unit == pytest.approx(0.0254 / 0.45)


def test_asf_units_dof_order_limits_and_spacing():
    text = "\r\n".join([
        "# comment", ":version 1.10", ":name test", ":units", "  mass 1.0", "  length 1", "  angle rad",
        ":documentation", "  free text :with colon-like words", ":root", "   order RX RY RZ TX TY TZ",
        "   axis ZYX", "   position 1 2 3", "   orientation 0 0 0",
        ":bonedata", " begin", " id 1", " name a", " direction 0 2 0", " length 3",
        " axis 0 0 1.5707963267948966 XYZ", " dof rz rx  l", " limits (-1.0 1.0)", "  (-inf inf)",
        "  (0 2)", " end", ":hierarchy", " begin", "  root a", " end", ""])
    skel = parse_asf(text, "t.asf")
    b = skel.bone("a")
    assert skel.angle == "rad" and skel.root_order == ("rx", "ry", "rz", "tx", "ty", "tz")
    assert skel.root_axis == "ZYX" and np.allclose(skel.root_position, [1, 2, 3])
    assert b.dof == ("rz", "rx", "l")
    assert np.allclose(b.direction, [0, 1, 0]) and b.length == 3
    assert np.isclose(b.axis[2], np.pi / 2)
    assert b.limits[1] == (-np.inf, np.inf) and b.limits[0] == (-1.0, 1.0)


@pytest.mark.parametrize("word, angle", [("degrees", "deg"), ("Degree", "deg"), ("radians", "rad"),
                                         ("RADIAN", "rad"), ("deg", "deg"), ("rad", "rad")])
def test_asf_angle_units_spelled_out(word, angle):
    skel = parse_asf(f":units\n  angle {word}\n:root\n  order TX TY TZ RX RY RZ\n  axis XYZ\n"
                     ":bonedata\n:hierarchy\n begin\n end\n", "u.asf")
    assert skel.angle == angle


def test_asf_angle_unit_not_an_angle_is_refused():
    with pytest.raises(AcclaimError, match=r"^u\.asf:2: angle unit must be deg or rad, found 'grad'$"):
        parse_asf(":units\n  angle grad\n", "u.asf")


@pytest.mark.parametrize("text, fragment", [
    (":bonedata\n begin\n name a\n direction 0 x 0\n end\n", "line 4"),
    (":bonedata\n begin\n name a\n length nan\n end\n", "finite"),
    (":bonedata\n begin\n name a\n", "no 'end'"),
    (":hierarchy\n begin\n root b\n end\n:bonedata\n begin\n name a\n end\n", "unknown bone 'b'"),
    ("junk junk\n", "before the first section"),
    ("", "not an ASF"),
])
def test_asf_errors_name_line_and_reason(text, fragment):
    with pytest.raises(AcclaimError) as err:
        parse_asf(text, "bad.asf")
    message = str(err.value)
    assert message.startswith("bad.asf")
    if fragment.startswith("line "):
        assert err.value.line == int(fragment.split()[1])
    else:
        assert fragment in message


def test_fast_parse_equals_line_by_line_parse(cmu):
    for clip in ("35_01", "16_15", "05_04", "143_35"):
        path = cmu / "asfamc" / clip.split("_")[0] / f"{clip}.amc"
        skel = read_asf(find_asf(path))
        fast = read_amc(path, skel)
        data = open(path, "rb").read()
        lines = data.decode("latin-1").splitlines()
        first = next(i for i, l in enumerate(lines) if l.strip().isdigit())
        from motion_index.io_amc.amc import _expected
        from motion_index.io_amc.amc import _content_lines
        rows, numbers = _content_lines(lines, first)
        exact = _parse_exact(rows, numbers, _expected(skel), str(path), False)
        assert np.array_equal(fast.frames, exact.frames)
        for name, values in exact.channels.items():
            dofs = _expected(skel)[name]
            rot = [k for k, d in enumerate(dofs) if d.startswith("r")]
            values = values.copy()
            values[:, rot] *= np.pi / 180
            assert np.allclose(fast.channels[name], values, atol=0, rtol=1e-15)
        # frame count against the file itself
        assert fast.frame_count == sum(1 for l in lines if l.strip().isdigit())


def test_crlf_and_lf_give_the_same_motion(cmu, tmp_path):
    src = cmu / "asfamc" / "35" / "35_01.amc"
    data = open(src, "rb").read()
    lf = tmp_path / "35_01.amc"
    lf.write_bytes(data.replace(b"\r\n", b"\n"))
    skel = read_asf(cmu / "asfamc" / "35" / "35.asf")
    a, b = read_amc(src, skel), read_amc(lf, skel)
    for name in a.channels:
        assert np.array_equal(a.channels[name], b.channels[name])


def test_radians_header_matches_degrees(cmu):
    skel = read_asf(cmu / "asfamc" / "35" / "35.asf")
    text = open(cmu / "asfamc" / "35" / "35_01.amc", encoding="latin-1").read()
    deg = parse_amc(text, skel, "d.amc")
    lines = text.splitlines()
    out = []
    from motion_index.io_amc.amc import _expected
    exp = _expected(skel)
    for line in lines:
        t = line.split()
        if t and t[0] in exp:
            vals = [float(v) for v in t[1:]]
            vals = [np.radians(v) if d.startswith("r") else v for v, d in zip(vals, exp[t[0]])]
            line = t[0] + " " + " ".join(repr(v) for v in vals)
        elif line.strip() == ":DEGREES":
            line = ":RADIANS"
        out.append(line)
    rad = parse_amc("\n".join(out), skel, "r.amc")
    for name in deg.channels:
        assert np.allclose(deg.channels[name], rad.channels[name], atol=1e-12)


def test_broken_files_name_the_last_complete_frame(cmu):
    cases = [("07_12_truncated.amc", "07", 244), ("64_golf_01_last_frame_partial.amc", "64", 443)]
    for name, subject, last in cases:
        path = cmu / "broken" / name
        skel = read_asf(cmu / "asfamc" / subject / f"{subject}.asf")
        with pytest.raises(AcclaimError) as err:
            read_amc(path, skel)
        assert name in str(err.value) and f"last complete frame is {last}" in str(err.value)
        assert err.value.line is not None
        kept = read_amc(path, skel, keep_complete=True)
        assert kept.frame_count == last and not kept.complete
        n_lines = open(path, "rb").read().count(b"\n")
        assert kept.frames[-1] == last and err.value.line >= n_lines - 1


def test_fk_keeps_bone_lengths_and_rest_pose(cmu):
    clip = load_clip(cmu / "asfamc" / "16" / "16_15.amc")
    scale = clip.skeleton.meters_per_unit
    pos = clip.positions()
    rest = clip.rest
    lengths = np.linalg.norm(pos[:, 1:] - pos[:, rest.parents[1:]], axis=-1)
    want = scale * np.array([b.length for b in clip.skeleton.bones])
    assert np.allclose(lengths, want[None], atol=1e-9)
    # all dof zero and no translation gives the ASF rest pose: tails from directions x lengths
    zero = clip.rotations[:2].copy()
    zero[...] = [1, 0, 0, 0]
    from motion_index.io_amc.kinematics import forward_kinematics
    p, _ = forward_kinematics(rest, np.zeros((2, 3)), zero, 1.0, blender=False)
    tails = {"root": np.zeros(3)}
    for b in clip.skeleton.bones:
        tails[b.name] = tails[b.parent] + b.length * b.direction
    assert np.allclose(p[0], [tails[n] for n in rest.names])


def test_fk_matches_a_per_frame_textbook_chain(cmu):
    """A plain per-frame, per-bone evaluation of the Acclaim formulas, from the raw AMC values."""
    path = cmu / "asfamc" / "35" / "35_01.amc"
    skel = read_asf(cmu / "asfamc" / "35" / "35.asf")
    motion = read_amc(path, skel)
    clip = load_clip(path)
    pos = clip.positions(scale=1.0, blender=False)

    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
                "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]

    for f in (0, 100, 357):
        world = {}
        tail = {}
        r = motion.channels["root"][f]
        m = np.eye(3)
        for d, v in zip(skel.root_order, r):
            if d[0] == "r":
                m = rot(d[1], v) @ m
        world["root"] = m
        tail["root"] = r[:3]
        for b in skel.bones:
            c = np.eye(3)
            for axis, a in zip(b.axis_order.lower(), b.axis):
                c = rot(axis, a) @ c
            m = np.eye(3)
            if b.name in motion.channels:
                for d, v in zip(b.dof, motion.channels[b.name][f]):
                    m = rot(d[1], v) @ m
            world[b.name] = world[b.parent] @ c @ m @ c.T
            tail[b.name] = tail[b.parent] + world[b.name] @ (b.length * b.direction)
        assert np.allclose(pos[f], [tail[n] for n in clip.rest.names], atol=1e-9)


def test_quaternion_helpers_against_matrices():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (50, 3))
    for order in ("XYZ", "ZXY", "YZX"):
        m = euler_matrix(angles, order)
        q = matrix_to_quat(m)
        assert np.allclose(quat_to_matrix(q), m, atol=1e-12)
        assert np.allclose(quat_to_matrix(euler_quat(angles, order)), m, atol=1e-12)
        assert np.allclose(quat_to_matrix(euler_quat(angles[:, :2], order[:2])), euler_matrix(angles[:, :2], order[:2]))
    a, b = matrix_to_quat(euler_matrix(angles[:25], "XYZ")), matrix_to_quat(euler_matrix(angles[25:], "XYZ"))
    ab = quat_multiply(a, b)
    assert np.allclose(quat_to_matrix(ab), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
    rel = np.swapaxes(quat_to_matrix(a), -1, -2) @ quat_to_matrix(b)
    theta = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.allclose(quat_angle(a, b), theta, atol=1e-6)
    half = slerp(a, b, 0.5)
    assert np.allclose(quat_angle(a, half), theta / 2, atol=1e-6)


def test_resampling_exact_for_whole_ratios_and_slerp_otherwise(cmu):
    clip = load_clip(cmu / "asfamc" / "35" / "35_01.amc")
    down = clip.resampled(30)
    assert np.array_equal(down.translation, clip.translation[::4])
    assert np.array_equal(down.rotations, clip.rotations[::4])
    t = sample_times(clip.frame_count, 120, 50)
    assert t[-1] <= clip.frame_count - 1 and np.allclose(np.diff(t), 2.4)
    trans, rots = resample(clip.translation, clip.rotations, 120, 50)
    # frame 1 of 50 fps lies at 2.4 source frames: lerp between 2 and 3, slerp likewise
    assert np.allclose(trans[1], clip.translation[2] * 0.6 + clip.translation[3] * 0.4)
    want = slerp(clip.rotations[2], clip.rotations[3], np.full(clip.rotations.shape[1], 0.4))
    assert np.allclose(rots[1], want)
    up = clip.resampled(240)
    assert up.frame_count == 2 * clip.frame_count - 1
    assert np.allclose(up.translation[::2], clip.translation)


def test_find_asf_by_subject_number(cmu, tmp_path):
    assert os.path.basename(find_asf(cmu / "asfamc" / "35" / "35_01.amc")) == "35.asf"
    lone = tmp_path / "x_01.amc"
    lone.write_text("1\n")
    with pytest.raises(AcclaimError, match="no skeleton found"):
        find_asf(lone)


def test_comments_and_blank_lines_anywhere_change_nothing(cmu):
    path = cmu / "asfamc" / "35" / "35_01.amc"
    skel = read_asf(cmu / "asfamc" / "35" / "35.asf")
    data = open(path, "rb").read()
    noisy = data.replace(b"\r\nroot", b"\r\n\r\n  # note\r\nroot", 7) + b"\r\n# the end\r\n\r\n"
    spaced = data.replace(b"\r\nroot", b"\r\n   \r\nroot", 3)
    assert np.array_equal(parse_amc(spaced, skel, "spaced.amc").channels["root"], read_amc(path, skel).channels["root"])
    a, b = read_amc(path, skel), parse_amc(noisy, skel, "noisy.amc")
    assert np.array_equal(a.frames, b.frames)
    for name in a.channels:
        assert np.array_equal(a.channels[name], b.channels[name])
    bad = noisy.replace(b"rtibia", b"rtibiaX", 1)
    with pytest.raises(AcclaimError) as err:
        parse_amc(bad, skel, "noisy.amc")
    lines = bad.decode("latin-1").splitlines()
    assert lines[err.value.line - 1].startswith("rtibiaX")
