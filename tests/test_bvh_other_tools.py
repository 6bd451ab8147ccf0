"""BVH files as tools other than CMU's write them: a Frames count other than the data lines, leaf
joints without an End Site, Kinect v2 / Rokoko / Xsens / Blender ``.001`` joint names, a joint
name used twice.

References: Blender's own BVH importer (every data line read, bone heads after frame_set), the
real files of ../shared/cmu/bvh with their End Site blocks (against the same files without them),
and hand-written expectations of which canonical joint each name is.
"""

import os
import re
import warnings

import numpy as np
import pytest

from motion_index.io_amc import canonical as cn
from motion_index.io_amc.bvh import forward_kinematics, parse_bvh, read_bvh
from motion_index.io_amc.bvh_canonical import canonical_motion, map_skeleton
from motion_index.io_amc.errors import AcclaimError, MotionWarning, SkeletonWarning
from motion_index.io_amc.skeleton import Y_UP_TO_Z_UP

DATA = os.environ.get("MOTION_INDEX_DATA") or os.path.join(os.path.dirname(__file__), "..", "..", "shared", "cmu")
needs_data = pytest.mark.skipif(not os.path.isdir(os.path.join(DATA, "bvh")),
                                reason=f"real BVH files not found at {DATA}/bvh (set MOTION_INDEX_DATA)")


def _real(name):
    with open(os.path.join(DATA, "bvh", name), encoding="latin-1") as f:
        return f.read()


def _with_frames(text, frames):
    """The file with its ``Frames:`` line saying ``frames``."""
    return re.sub(r"(?m)^Frames:.*$", f"Frames:\t{frames}", text, count=1)


def _data_lines(text):
    return len([s for s in text.split("Frame Time:", 1)[1].splitlines()[1:] if s.strip()])


# --- 1. a Frames count other than the data lines ---------------------------------------------

SMALL = ("HIERARCHY\nROOT hip\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
         "Yrotation\n JOINT a\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n"
         "   OFFSET 0 5 0\n  }\n }\n}\nMOTION\nFrames: {n}\nFrame Time: 0.0083333\n")
FRAMES_LINE = 17


@pytest.mark.parametrize("stated, rows", [(2, 1), (2, 3), (0, 2), (100, 4)])
def test_a_frames_count_other_than_the_data_lines_reads_every_line_with_a_warning(stated, rows):
    """Refused before ("truncated file: Frames says 2, the file holds 1", "more frames than the
    header's Frames"); Blender's importer reads every data line."""
    lines = [f"{k} 1 2 {10 * k} 0 0 0 0 0" for k in range(rows)]
    text = SMALL.replace("{n}", str(stated)) + "\n".join(lines) + "\n"
    with pytest.warns(MotionWarning) as caught:
        b = parse_bvh(text, "count.bvh")
    assert b.frame_count == rows and b.complete
    np.testing.assert_allclose(b.motion[:, 0], np.arange(rows))
    message = str(caught[0].message)
    assert message.startswith(f"count.bvh:{FRAMES_LINE}:")
    assert f"Frames says {stated}" in message and f"holds {rows} frames" in message
    assert b.warnings == [message]


def test_a_matching_frames_count_gives_no_warning():
    text = SMALL.replace("{n}", "2") + "0 1 2 0 0 0 0 0 0\n1 1 2 0 0 0 0 0 0\n"
    with warnings.catch_warnings():
        warnings.simplefilter("error", MotionWarning)
        b = parse_bvh(text, "ok.bvh")
    assert b.frame_count == 2 and b.warnings == []


@pytest.mark.parametrize("rows, line, words", [
    (["0 1 2 0 0 0 0 0 0", "1 1 2 0 0 0 0", "1 1 2 0 0 0 0 0 0"], 20, "frame 2 has 7 values"),
    (["0 1 2 0 0 0 0 0 0", "1 1 2 0 0 0 0 0 0 5", "1 1 2 0 0 0 0 0 0"], 20, "frame 2 has 10 values"),
    (["0 1 2 0 0 0 0 0 0", "1 1 2 0 0 0 0 0 0", "1 1 2 0"], 21, "truncated file: frame 3 has 4 of 9"),
])
def test_a_short_or_long_data_line_is_still_an_error_whatever_the_frames_count(rows, line, words):
    for stated in (len(rows), 1, 50):
        with pytest.raises(AcclaimError, match=words) as e:
            parse_bvh(SMALL.replace("{n}", str(stated)) + "\n".join(rows) + "\n", "cut.bvh")
        assert e.value.path == "cut.bvh" and e.value.line == line


def test_a_dropped_truncated_frame_is_not_a_frames_count_warning():
    """keep_complete drops a cut last frame (``complete`` False); with a matching count no warning."""
    text = SMALL.replace("{n}", "2") + "0 1 2 0 0 0 0 0 0\n1 1 2 0\n"
    with warnings.catch_warnings():
        warnings.simplefilter("error", MotionWarning)
        b = parse_bvh(text, "t.bvh", keep_complete=True)
    assert b.frame_count == 1 and not b.complete and b.warnings == []


@needs_data
@pytest.mark.parametrize("change", [-100, +100])
def test_a_wrong_frames_count_reads_as_blenders_importer_reads_it(tmp_path, change):
    """07_01.bvh with its Frames line off by 100: every data line is a frame, as in Blender's
    importer (its action spans them all and its bone heads at the last line are the reader's)."""
    text = _real("07_01.bvh")
    rows = _data_lines(text)
    path = tmp_path / "count.bvh"
    path.write_text(_with_frames(text, rows + change), encoding="latin-1")
    with pytest.warns(MotionWarning, match=rf"count\.bvh:\d+: Frames says {rows + change}, the file holds {rows}"):
        b = read_bvh(path)
    assert b.frame_count == rows
    with pytest.warns(MotionWarning):
        canon = canonical_motion(read_bvh(path))
    assert any(f"Frames says {rows + change}" in w for w in canon.warnings)   # what the library reports
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.01, rotate_mode="NATIVE")
    ob = bpy.context.active_object
    first, last = ob.animation_data.action.frame_range
    assert (first, last) == (1, rows)
    _, heads = forward_kinematics(b)
    mine = 0.01 * heads @ Y_UP_TO_Z_UP.T
    for f in (1, rows):
        bpy.context.scene.frame_set(f)
        err = max(np.abs(np.array(ob.matrix_world @ ob.pose.bones[j.name].head) - mine[f - 1, k]).max()
                  for k, j in enumerate(b.joints))
        assert err < 1e-3, f


# --- 2. leaf joints without an End Site ---------------------------------------------------------

def _without_end_sites(text):
    out = re.sub(r"\n[ \t]*End Site[^\n]*\n[ \t]*\{[^}]*\}[^\n]*", "", text)
    assert "End Site" not in out and out.count("{") == out.count("}")
    return out


# (file, canonical chain tips, tolerance in meters, closer than a zero-length leaf). Measured with
# the estimate: mb75 head 0.58 cm, toes 0.65, fingers 0.01, thumbs 3.9 (its thumbs lie along the
# hand, CMU's point 45 degrees forward: no better than the zero-length 3.5 to 4.9 cm); 07_01's foot
# (no toe joint) 4.4 cm, its toe tip 6.6 (its End Site makes a shorter foot than CMU's proportions).
# Zero-length leaves (before) were 2.4 to 12.7 cm off.
LEAF_CASES = [("16_15_imusim-mb75.bvh", ["head", "ltoes", "rtoes", "lfingers", "rfingers"], 0.01, True),
              ("16_15_imusim-mb75.bvh", ["lthumb", "rthumb"], 0.045, False),
              ("07_01.bvh", ["lfoot", "rfoot", "ltoes", "rtoes"], 0.07, True)]


@needs_data
@pytest.mark.parametrize("name, tips, tolerance, closer", LEAF_CASES)
def test_leaves_without_end_sites_end_near_where_the_end_sites_put_them(name, tips, tolerance, closer):
    """The same file without its End Site blocks: the chain tips its leaves carry stay within
    ``tolerance`` of the original's on every frame and (``closer``) at most 0.6 times as far as a
    zero-length leaf (its head) puts them."""
    text = _real(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = canonical_motion(parse_bvh(text, name))
        bare = canonical_motion(parse_bvh(_without_end_sites(text), name))
    idx = [cn.JOINTS.index(t) for t in tips]
    err = np.linalg.norm(bare.positions[:, idx] - full.positions[:, idx], axis=-1)
    assert err.max() < tolerance, dict(zip(tips, err.max(axis=0)))
    # the leaf's head: where a zero-length leaf put every tip
    _, heads = forward_kinematics(parse_bvh(_without_end_sites(text), name))
    m = map_skeleton(parse_bvh(_without_end_sites(text), name)).joints
    owners = [m.get(t) for t in tips]
    for k, (t, j) in enumerate(zip(tips, owners)):
        if j is None:   # a chain tip past the last joint (07_01's toes end past its foot)
            j = m[t.replace("toes", "foot")]
        zero = full.scale * (heads[full.frame_map - 1, j] @ Y_UP_TO_Z_UP.T)
        before = np.median(np.linalg.norm(zero - full.positions[:, idx[k]], axis=-1))
        assert not closer or np.median(err[:, k]) < 0.6 * before, (t, np.median(err[:, k]), before)


def test_a_leaf_without_an_end_site_continues_its_chain_at_cmu_proportions():
    """A hand-made chain: a Head leaf on a Neck gets the head's CMU length relative to the neck
    (1.53 / (1.46 + 1.51)) along the neck's line; a foot leaf without toes points forward (+Z, the
    way the figure faces), not on down the shin."""
    from motion_index.io_amc.bvh_canonical import leaf_ends
    text = ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
            "Xrotation Yrotation\n"
            " JOINT Spine\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
            "  JOINT Neck\n  {\n   OFFSET 0 30 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
            "   JOINT Head\n   {\n    OFFSET 0 12 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n   }\n  }\n"
            + "".join(f"  JOINT {s}Arm\n  {{\n   OFFSET {x} 25 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
                      f"   JOINT {s}ForeArm\n   {{\n    OFFSET {x * 2} 0 0\n    CHANNELS 3 Zrotation Xrotation "
                      "Yrotation\n   }\n  }\n" for s, x in (("Left", 15), ("Right", -15)))
            + " }\n"
            + "".join(f" JOINT {s}UpLeg\n {{\n  OFFSET {x} -5 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
                      f"  JOINT {s}Leg\n  {{\n   OFFSET 0 -40 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
                      f"   JOINT {s}Foot\n   {{\n    OFFSET 0 -40 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
                      "   }\n  }\n }\n" for s, x in (("Left", 9), ("Right", -9)))
            + "}\nMOTION\nFrames: 1\nFrame Time: 0.0333333\n" + " ".join(["0"] * (6 + 3 * 13)) + "\n")
    b = parse_bvh(text, "kinect-like.bvh")
    ends = leaf_ends(b, map_skeleton(b))
    by_name = {b.joints[j].name: v for j, v in ends.items()}
    head = by_name["Head"]
    np.testing.assert_allclose(np.linalg.norm(head), 12 * 1.53 / (1.46 + 1.51), rtol=0.05)
    assert head[1] / np.linalg.norm(head) > 0.95           # up, along the neck
    foot = by_name["LeftFoot"] / np.linalg.norm(by_name["LeftFoot"])
    assert foot[2] > 0.9                                    # forward, as CMU's foot and toes
    assert set(by_name) == {"Head", "LeftFoot", "RightFoot", "LeftForeArm", "RightForeArm"}
    canon = canonical_motion(b)
    pos = canon.positions[0]
    assert np.linalg.norm(pos[cn.JOINTS.index("head")] - pos[cn.JOINTS.index("upperneck")]) > 0.05


# --- 3. Kinect v2, Rokoko and Blender duplicate names ---------------------------------------------

# Kinect v2's 25 joints (JointType), its hierarchy and a T-pose rest in centimetres (Y up, facing +Z)
KINECT = [("SpineBase", None, (0, 95, 0)), ("SpineMid", "SpineBase", (0, 25, 0)),
          ("SpineShoulder", "SpineMid", (0, 22, 0)), ("Neck", "SpineShoulder", (0, 6, 0)),
          ("Head", "Neck", (0, 14, 0))] + [
    row for s, x in (("Left", 1), ("Right", -1)) for row in (
        (f"Shoulder{s}", "SpineShoulder", (17 * x, -3, 0)), (f"Elbow{s}", f"Shoulder{s}", (28 * x, 0, 0)),
        (f"Wrist{s}", f"Elbow{s}", (25 * x, 0, 0)), (f"Hand{s}", f"Wrist{s}", (8 * x, 0, 0)),
        (f"HandTip{s}", f"Hand{s}", (9 * x, 0, 0)), (f"Thumb{s}", f"Hand{s}", (3 * x, 0, 5)),
        (f"Hip{s}", "SpineBase", (9 * x, -6, 0)), (f"Knee{s}", f"Hip{s}", (0, -42, 1)),
        (f"Ankle{s}", f"Knee{s}", (0, -40, -2)), (f"Foot{s}", f"Ankle{s}", (0, -6, 12)))]
KINECT_CANONICAL = {"root": "SpineBase", "lowerback": "SpineMid", "thorax": "SpineShoulder", "lowerneck": "Neck",
                    "head": "Head"}
KINECT_CANONICAL.update({f"{s[0].lower()}{c}": f"{k}{s}" for s in ("Left", "Right") for c, k in (
    ("humerus", "Shoulder"), ("radius", "Elbow"), ("wrist", "Wrist"), ("hand", "Hand"), ("fingers", "HandTip"),
    ("thumb", "Thumb"), ("femur", "Hip"), ("tibia", "Knee"), ("foot", "Ankle"), ("toes", "Foot"))})


def _bvh_text(rows, rename=None, frames=2):
    """A BVH of (name, parent, offset) rows, parents first, no End Sites, 3 rotations per joint
    (6 on the root), ``frames`` frames of small turns."""
    rename = rename or {}
    kids = {}
    for name, parent, _ in rows:
        kids.setdefault(parent, []).append(name)
    offset = {name: off for name, _, off in rows}

    def block(name, depth):
        pad = "  " * depth
        chans = ("6 Xposition Yposition Zposition" if depth == 0 else "3") + " Zrotation Xrotation Yrotation"
        out = [f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {rename.get(name, name)}", f"{pad}{{",
               f"{pad}  OFFSET {' '.join(str(float(v)) for v in offset[name])}", f"{pad}  CHANNELS {chans}"]
        for k in kids.get(name, []):
            out += block(k, depth + 1)
        return out + [f"{pad}}}"]

    lines = ["HIERARCHY"] + block(rows[0][0], 0) + ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    n = 3 + 3 * len(rows)
    for f in range(frames):
        lines.append(" ".join(["0", "95", "0"] + [str(5.0 * f)] * (n - 3)))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name, cls, side", [
    ("SpineBase", "pelvis", None), ("SpineMid", "torso", None), ("SpineShoulder", "chest", None),
    ("Neck", "neck", None), ("Head", "head", None), ("ShoulderLeft", "collar", "l"), ("ElbowRight", "forearm", "r"),
    ("WristLeft", "hand", "l"), ("HandRight", "hand", "r"), ("HandTipLeft", "fingers", "l"),
    ("ThumbRight", "thumb", "r"), ("HipLeft", "thigh", "l"), ("KneeRight", "shin", "r"),
    ("AnkleLeft", "foot", "l"), ("FootRight", "foot", "r"),
    ("LeftFingerThumb1", "thumb", "l"), ("RightFingerThumb1", "thumb", "r"),
    ("LeftFingerIndex1", "fingers", "l"), ("RightFingerMiddle1", "fingers", "r"),
    ("L5", "torso", None), ("L3", "torso", None), ("T12", "torso", None), ("T8", "chest", None),
])
def test_new_spellings_are_in_the_name_table(name, cls, side):
    assert cn.classify(name) == (cls, side)


def test_a_kinect_v2_skeleton_maps_every_joint_to_its_canonical_joint():
    """Kinect's ShoulderLeft is the upper arm (its child is the elbow), AnkleLeft the foot and
    FootLeft the toes; SpineShoulder is the chest the arms branch from."""
    b = parse_bvh(_bvh_text(KINECT), "kinect.bvh")
    got = {c: b.joints[j].name for c, j in map_skeleton(b).joints.items()}
    assert got == KINECT_CANONICAL
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # an adult's size in cm, upright: no doubt to report
        canon = canonical_motion(b)
    assert canon.unit == "cm" and not canon.absent
    # CMU semantics: a canonical joint is the end of its bone, so lradius ends at the wrist, and the
    # shoulder width is measured from the humerus' start (ShoulderLeft) across
    pos = canon.positions[0]
    _, heads = forward_kinematics(b)
    world = 0.01 * heads[canon.frame_map[0] - 1] @ Y_UP_TO_Z_UP.T   # a rest first frame is left out
    index = {j.name: k for k, j in enumerate(b.joints)}
    for c, name in (("lradius", "WristLeft"), ("rhumerus", "ElbowRight"), ("ltibia", "AnkleLeft"),
                    ("rfoot", "FootRight"), ("upperneck", "Head")):
        np.testing.assert_allclose(pos[cn.JOINTS.index(c)], world[index[name]], atol=1e-9, err_msg=c)


@pytest.mark.parametrize("kind", ["every name", "one name"])
def test_blender_duplicate_suffixes_map_as_the_plain_names(kind):
    """``LeftLeg.001`` is LeftLeg (the shin), not a "leg1" (a thigh spelling); with every joint
    renamed (an armature duplicated in Blender) the mapping is the plain one."""
    from motion_index.io_amc.bvh_canonical import map_skeleton as mapping
    mixamo = {"SpineBase": "Hips", "SpineMid": "Spine", "SpineShoulder": "Spine2", "Neck": "Neck", "Head": "Head"}
    for s in ("Left", "Right"):
        mixamo.update({f"Shoulder{s}": f"{s}Arm", f"Elbow{s}": f"{s}ForeArm", f"Wrist{s}": f"{s}Hand",
                       f"Hand{s}": f"{s}HandMiddle1", f"HandTip{s}": f"{s}HandMiddle2",
                       f"Thumb{s}": f"{s}HandThumb1", f"Hip{s}": f"{s}UpLeg", f"Knee{s}": f"{s}Leg",
                       f"Ankle{s}": f"{s}Foot", f"Foot{s}": f"{s}ToeBase"})
    plain = parse_bvh(_bvh_text(KINECT, mixamo), "plain.bvh")
    want = {c: plain.joints[j].name for c, j in mapping(plain).joints.items()}
    assert want["ltibia"] == "LeftLeg" and want["rtibia"] == "RightLeg"
    if kind == "every name":
        dup = {k: v + ".001" for k, v in mixamo.items()}
    else:
        dup = dict(mixamo, KneeLeft="LeftLeg.001", ElbowRight="RightForeArm.002")
    b = parse_bvh(_bvh_text(KINECT, dup), "dup.bvh")
    got = {c: cn.without_duplicate_suffix(b.joints[j].name) or b.joints[j].name for c, j in mapping(b).joints.items()}
    assert got == want


def test_a_duplicate_beside_its_original_keeps_the_original_mapping():
    """``LeftArm`` and ``LeftArm.001`` (a twist bone copied in Blender): LeftArm stays the upper arm
    and the copy stays unmatched, as before; ``Head.001`` beside ``Head`` is ignored."""
    rows = KINECT + [("LeftArm.001", "ShoulderLeft", (10, 0, 0)), ("Head.001", "Head", (0, 5, 0))]
    rows = [(("LeftArm" if n == "ShoulderLeft" else n), ("LeftArm" if p == "ShoulderLeft" else p), o)
            for n, p, o in rows]
    b = parse_bvh(_bvh_text(rows), "twist.bvh")
    m = map_skeleton(b)
    got = {c: b.joints[j].name for c, j in m.joints.items()}
    assert got["lhumerus"] == "LeftArm" and got["head"] == "Head"
    assert "LeftArm.001" in m.ignored and "Head.001" in m.ignored


def _renamed(text, names):
    """The file with its joints renamed ({old: new}; others kept)."""
    return re.sub(r"(?m)^(\s*(?:ROOT|JOINT)\s+)(\S+)\s*$", lambda m: m.group(1) + names.get(m.group(2), m.group(2)), text)


@needs_data
def test_an_xsens_spine_gives_the_cmu_named_files_rotations():
    """16_15_imusim-mb75.bvh with Xsens MVN's segment names (Pelvis, L5, L3, T8, Neck, Head,
    LeftUpperLeg, LeftLowerLeg, LeftFoot, LeftToe, LeftShoulder, LeftUpperArm, LeftForeArm, LeftHand
    ...): the original's canonical positions and rotations. L5 and L3 were unmatched: the lower back
    was put on the line from the pelvis to T8 (0.8 cm off) and its turn went to the chest
    (11.7 degrees off)."""
    names = {"root": "Pelvis", "lowerback": "L5", "upperback": "L3", "thorax": "T8", "lowerneck": "Neck",
             "head": "Head"}
    for s, side in (("l", "Left"), ("r", "Right")):
        names.update({f"{s}{a}": f"{side}{b}" for a, b in (
            ("femur", "UpperLeg"), ("tibia", "LowerLeg"), ("foot", "Foot"), ("toes", "Toe"), ("clavicle", "Shoulder"),
            ("humerus", "UpperArm"), ("radius", "ForeArm"), ("wrist", "Hand"))})
    text = _real("16_15_imusim-mb75.bvh")
    xsens = parse_bvh(_renamed(text, names).encode(), "xsens.bvh")
    assert [j.name for j in xsens.joints][:4] == ["Pelvis", "L5", "L3", "T8"]
    got, want = canonical_motion(xsens), canonical_motion(parse_bvh(text.encode(), "cmu.bvh"))
    assert np.abs(got.positions - want.positions).max() < 1e-9
    assert np.abs(np.abs(np.sum(got.local * want.local, axis=-1)) - 1).max() < 1e-9


@needs_data
def test_a_joint_name_used_twice_is_read_as_blenders_importer_names_it():
    """07_03.bvh with both index fingers' middle joints named ``Index2`` (a file Blender's importer
    reads since its issue #109399): the second is ``Index2.001``, as there, with a warning naming
    its line, and the motion is the original's (it was refused: 'joint name used twice')."""
    text = re.sub(r"(?m)^(\s*JOINT )[lr]Index2\s*$", r"\1Index2", _real("07_03.bvh"))
    lines = [k + 1 for k, s in enumerate(text.splitlines()) if s.strip() == "JOINT Index2"]
    assert len(lines) == 2
    with pytest.warns(SkeletonWarning, match=f"dup.bvh:{lines[1]}: joint name 'Index2' is used twice") as w:
        b = parse_bvh(text.encode(), "dup.bvh")
    assert len(w) == 1 and len(b.warnings) == 1
    assert [j.name for j in b.joints if "Index2" in j.name] == ["Index2", "Index2.001"]
    three = re.sub(r"(?m)^(\s*JOINT )[lr]Index1\s*$", r"\1Index2", text)   # and a third: .002
    with pytest.warns(SkeletonWarning):
        assert [j.name for j in parse_bvh(three.encode(), "x.bvh").joints if "Index2" in j.name] == \
            ["Index2", "Index2.001", "Index2.002", "Index2.003"]
    original = canonical_motion(parse_bvh(_real("07_03.bvh").encode(), "07_03.bvh"))
    got = canonical_motion(b)
    assert np.array_equal(got.positions, original.positions) and np.array_equal(got.local, original.local)
