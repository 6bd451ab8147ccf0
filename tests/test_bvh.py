"""BVH reader, canonical body, units, T-pose frame, library scanning of BVH files.

References: Blender's own BVH importer (bone heads after frame_set), scipy's Euler conversion (in
the flavour writer), the AMC twins of ../shared/cmu/bvh, and hand-written expectations of which
canonical joint each flavour's joint is.
"""

import os
import shutil

import numpy as np
import pytest

from motion_index.io_amc.bvh import read_bvh, parse_bvh, forward_kinematics
from motion_index.io_amc.bvh_canonical import canonical_motion, map_skeleton
from motion_index.io_amc.errors import AcclaimError
from motion_index.io_amc import canonical as cn
from motion_index.io_amc.skeleton import Y_UP_TO_Z_UP



def _flavours():
    """tests/bvh_flavours.py, loaded by path (tests is not a package)."""
    import importlib.util
    import pathlib
    import sys
    name = "motion_index_test_bvh_flavours"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).with_name("bvh_flavours.py"))
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


FLAVOURS, ROLE_CANONICAL, write = _flavours().FLAVOURS, _flavours().ROLE_CANONICAL, _flavours().write

DATA = os.environ.get("MOTION_INDEX_DATA") or os.path.join(os.path.dirname(__file__), "..", "..", "shared", "cmu")
needs_data = pytest.mark.skipif(not os.path.isdir(os.path.join(DATA, "bvh")),
                                reason=f"real BVH files not found at {DATA}/bvh (set MOTION_INDEX_DATA)")
# joint end points every flavour has (daz has no toe joint, so its foot ends on the line to the toe tip)
LIMB = [f"{s}{b}" for s in "lr" for b in ("femur", "tibia", "humerus", "radius", "wrist")]

SMALL = """HIERARCHY\r\nROOT hip\r\n{\r\n\tOFFSET 0 0 0\r\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\r\n\tJOINT a\r\n\t{\r\n\t\tOFFSET 0 10 0\r\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r\n\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 5 0\r\n\t\t}\r\n\t}\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.0083333\r\n"""


def small(rows):
    return SMALL + "".join(r + "\r\n" for r in rows)


# --- reader -------------------------------------------------------------------------------

def test_reader_line_ends_tabs_and_values():
    for nl in ("\r\n", "\n", "\r"):
        text = small(["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 90"]).replace("\r\n", nl)
        b = parse_bvh(text, "x.bvh")
        assert b.names == ["hip", "a"] and b.frame_count == 2 and b.fps == 120.0
        assert b.motion[0, 3] == 90 and b.joints[1].rotation_order == "ZXY"
        np.testing.assert_allclose(b.joints[1].end_site, [0, 5, 0])
        w, h = forward_kinematics(b)
        np.testing.assert_allclose(h[0, 1], [0 - 10, 1, 2], atol=1e-9)  # Z 90 turns +Y into -X
    bom = parse_bvh(b"\xef\xbb\xbf" + small(["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 90"]).encode(), "bom.bvh")
    assert bom.names == ["hip", "a"]


@pytest.mark.parametrize("rows,line,words", [
    (["0 1 2 90 0 0 0 0 0", "1 1 nan 0 0 0 0 0 0"], 20, "NaN"),
    (["0 1 2 90 0 0 0 0 inf", "1 1 1 0 0 0 0 0 0"], 19, "NaN or infinite"),
    (["0 1 2 90 0 0 0 0 1e12", "1 1 1 0 0 0 0 0 0"], 19, "out of range"),
    (["0 1 2 90 0 0 0 0", "1 1 1 0 0 0 0 0 0"], 19, "has 8 values"),
    (["0 1 2 90 0 0 0 0 0", "1 1 1 0 0"], 20, "last complete frame is 1"),
    (["0 1 2 90 0 0 0 0 0", "1 1 x 0 0 0 0 0 0"], 20, "not a number"),
    (["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 0", "1 1 1 0 0 0 0 0 0 0"], 21, "has 10 values"),
    (["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0", "1 1 1 0 0 0 0 0 0"], 20, "has 6 values"),
])
def test_reader_bad_motion_names_file_and_line(rows, line, words):
    with pytest.raises(AcclaimError, match=words) as e:
        parse_bvh(small(rows), "bad.bvh")
    assert e.value.path == "bad.bvh" and e.value.line == line


def test_reader_keep_complete_and_bad_hierarchy(tmp_path):
    b = parse_bvh(small(["0 1 2 90 0 0 0 0 0", "1 1 1 0"]), "t.bvh", keep_complete=True)
    assert b.frame_count == 1 and not b.complete
    for text, words in [(SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Qrotation"), "unknown channel"),
                        (SMALL.replace("OFFSET 0 10 0", "OFFSET 0 10"), "OFFSET needs 3"),
                        (SMALL.replace("\t}\r\n}\r\nMOTION", "\t}\r\nMOTION"), "missing '}'"),
                        (SMALL.split("MOTION")[0], "no MOTION"), ("hello", "HIERARCHY expected")]:
        with pytest.raises(AcclaimError, match=words):
            parse_bvh(text, "h.bvh")


@pytest.mark.parametrize("edit", [
    lambda t: t.replace("Frame Time:", "Frame\tTime:"),
    lambda t: t.replace("Frame Time:", "frame  TIME:"),
    lambda t: t.replace("ROOT hip\r\n{", "ROOT hip {").replace("JOINT a\r\n\t{", "JOINT a\t{")
               .replace("End Site\r\n\t\t{", "End Site {"),
], ids=["tab", "two spaces", "braces on the joint lines"])
def test_reader_takes_any_space_in_frame_time_and_braces_on_the_joint_line(edit):
    """Refused before: "'Frame Time:' expected", and "OFFSET outside a joint" for ``ROOT hip {``."""
    b = parse_bvh(edit(small(["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 90"])), "x.bvh")
    assert b.names == ["hip", "a"] and [j.parent for j in b.joints] == [-1, 0] and b.fps == 120.0
    np.testing.assert_allclose(b.joints[1].offset, [0, 10, 0])
    np.testing.assert_allclose(b.joints[1].end_site, [0, 5, 0])
    assert b.joints[0].end_site is None and b.joints[1].channels == ("Zrotation", "Xrotation", "Yrotation")
    np.testing.assert_allclose(b.motion[1], [1, 1, 1, 0, 0, 0, 0, 0, 90])


def test_reader_refuses_a_joint_whose_block_does_not_open():
    """``JOINT a`` then its OFFSET without ``{``: the OFFSET went to the joint above (hip)."""
    with pytest.raises(AcclaimError, match=r"'\{' expected to open the block of line 6") as e:
        parse_bvh(SMALL.replace("JOINT a\r\n\t{\r\n", "JOINT a\r\n"), "b.bvh")
    assert e.value.line == 7


def test_reader_bounded_and_regular_files_only(tmp_path):
    p = tmp_path / "a.bvh"
    p.write_text(small(["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 0"]))
    with pytest.raises(AcclaimError, match="larger than"):
        read_bvh(p, max_bytes=100)
    with pytest.raises(AcclaimError, match="not a regular file"):
        read_bvh(tmp_path)
    fifo = tmp_path / "f.bvh"
    os.mkfifo(fifo)
    with pytest.raises(AcclaimError, match="not a regular file"):  # must not block on open
        read_bvh(fifo)
    with pytest.raises(AcclaimError, match="cannot read"):
        read_bvh(tmp_path / "missing.bvh")


def _chain_bvh(joints):
    """A BVH of one chain of ``joints`` joints (the root included), one frame."""
    head = "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
    body = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 0\n" for i in range(1, joints))
    return head + body + "}\n" * joints + "MOTION\nFrames: 1\nFrame Time: 0.0333\n0 0 0\n"


def test_reader_refuses_more_joints_than_a_body_and_files_too_large_to_read(tmp_path):
    """As an ASF's bones and an AMC's size: at most 10,000 joints (a million took 51 s to refuse as
    an unknown skeleton) and 128 MB (the limit was 2 GB: a 500 MB file took 80 s and 7.2 GB to read,
    a 2 GB one more memory than this machine has; a sparse one was read whole)."""
    import time
    MAX_JOINTS, MAX_BYTES = 10_000, 128 * 2**20
    assert len(parse_bvh(_chain_bvh(MAX_JOINTS), "chain.bvh").joints) == MAX_JOINTS
    with pytest.raises(AcclaimError, match="more than 10000 joints") as e:
        parse_bvh(_chain_bvh(MAX_JOINTS + 1), "chain.bvh")
    assert e.value.line == 6 + 4 * (MAX_JOINTS - 1)   # the JOINT line of joint 10,001
    big = tmp_path / "big.bvh"
    big.write_text(small(["0 1 2 90 0 0 0 0 0"]))
    os.truncate(big, MAX_BYTES + 1)   # sparse: no disk used
    t0 = time.perf_counter()
    with pytest.raises(AcclaimError, match="larger than 128 MB") as e:
        read_bvh(big)
    assert time.perf_counter() - t0 < 1.0 and e.value.path == str(big)


# --- name table, flavours -------------------------------------------------------------------

@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_each_flavour_maps_to_the_expected_canonical_joints(tmp_path, flavour):
    joints = write(flavour, tmp_path / f"{flavour}.bvh")
    b = read_bvh(tmp_path / f"{flavour}.bvh")
    mapping = map_skeleton(b)
    for k, (name, _, _, role, side) in enumerate(joints):
        want = ROLE_CANONICAL[role].format(s=side)
        assert mapping.joints.get(want) == k, f"{flavour}: {name} should be {want}; got {mapping.describe(b)}"


def test_flavours_agree_on_canonical_limb_positions(tmp_path):
    """Same body and same rotations under six naming, channel and order conventions."""
    got = {}
    for flavour in FLAVOURS:
        write(flavour, tmp_path / f"{flavour}.bvh", newline="\r\n" if flavour == "daz" else "\n")
        cm = canonical_motion(read_bvh(tmp_path / f"{flavour}.bvh"))
        assert cm.unit == "cm" and not cm.dropped_first
        got[flavour] = cm
    idx = [cn.JOINTS.index(j) for j in ["root"] + LIMB]
    ref = got["cmu"].positions[:, idx]
    for flavour, cm in got.items():
        assert np.abs(cm.positions[:, idx] - ref).max() < 1e-5, flavour
        # rotations of the carried limbs agree as well (same rest pose: rest alignment identical)
        lim = [cn.JOINTS.index(j) for j in LIMB]
        dots = np.abs(np.sum(cm.world[:, lim] * got["cmu"].world[:, lim], axis=-1))
        assert dots.min() > 1 - 1e-8, flavour


def test_unknown_skeleton_lists_what_it_could_not_map(tmp_path):
    text = SMALL.replace("ROOT hip", "ROOT Blob").replace("JOINT a", "JOINT Tentacle")
    b = parse_bvh(small(["0 1 2 90 0 0 0 0 0", "1 1 1 0 0 0 0 0 0"]).replace("ROOT hip", "ROOT Blob")
                  .replace("JOINT a", "JOINT Tentacle"), "alien.bvh")
    with pytest.raises(AcclaimError, match="unknown skeleton.*root.*Blob, Tentacle") as e:
        map_skeleton(b)
    assert e.value.path == "alien.bvh" and text


def test_units_and_tpose_frame(tmp_path):
    for scale, unit in [(1.0, "cm"), (0.01, "m"), (1 / 2.54, "inch"), (10.0, "mm")]:
        write("daz", tmp_path / "u.bvh", scale=scale)
        cm = canonical_motion(read_bvh(tmp_path / "u.bvh"))
        assert cm.unit == unit
    write("daz", tmp_path / "u.bvh")
    a = canonical_motion(read_bvh(tmp_path / "u.bvh"))
    write("daz", tmp_path / "t.bvh", tpose=True)
    t = canonical_motion(read_bvh(tmp_path / "t.bvh"))
    assert t.dropped_first and t.frame_map[0] == 2 and t.file_frames == a.file_frames + 1
    np.testing.assert_allclose(t.positions, a.positions, atol=1e-6)


# --- Blender's importer as the reference ----------------------------------------------------

def _blender_heads(path, frames, scale):
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=str(path), global_scale=scale, rotate_mode="NATIVE")
    ob = bpy.context.active_object
    out = {}
    for f in frames:
        bpy.context.scene.frame_set(f)
        out[f] = {pb.name: np.array(ob.matrix_world @ pb.head) for pb in ob.pose.bones}
    return out


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_fk_matches_blenders_bvh_importer(tmp_path, flavour):
    path = tmp_path / f"{flavour}.bvh"
    write(flavour, path, frames=12)
    b = read_bvh(path)
    _, heads = forward_kinematics(b)
    mine = 0.01 * heads @ Y_UP_TO_Z_UP.T
    ref = _blender_heads(path, [1, 5, 12], 0.01)
    for f, bones in ref.items():
        for j, joint in enumerate(b.joints):
            got = bones[joint.name.replace(" ", "_")]
            assert np.abs(got - mine[f - 1, j]).max() < 1e-3, (flavour, joint.name, f)


@needs_data
@pytest.mark.parametrize("name", ["07_01.bvh", "16_15_imusim-mb75.bvh"])
def test_fk_matches_blender_on_real_files(name):
    path = os.path.join(DATA, "bvh", name)
    b = read_bvh(path)
    _, heads = forward_kinematics(b)
    mine = 0.01 * heads @ Y_UP_TO_Z_UP.T
    ref = _blender_heads(path, [1, 2, b.frame_count], 0.01)
    for f, bones in ref.items():
        err = max(np.abs(bones[j.name] - mine[f - 1, k]).max() for k, j in enumerate(b.joints))
        assert err < 1e-3


# --- real files: agreement with the AMC twins -------------------------------------------------

@needs_data
def test_mb75_canonical_positions_agree_with_the_amc_clip():
    """16_15_imusim-mb75.bvh has the subject's own skeleton (in cm): canonical joint positions must
    match the AMC clip's within 5 mm (measured: 1.2 mm mean after fitting one scale)."""
    from motion_index.io_amc.clip import load_clip
    from motion_index.indexers.motion_data import motion_data
    cm = canonical_motion(read_bvh(os.path.join(DATA, "bvh", "16_15_imusim-mb75.bvh")))
    amc = motion_data(load_clip(os.path.join(DATA, "asfamc", "16", "16_15.amc")), fps=120)
    assert cm.unit == "cm" and not cm.dropped_first and len(cm.positions) == amc.frame_count
    idx = [amc.joint_names.index(j) for j in cn.JOINTS]
    p, q = cm.positions - cm.positions[:, :1], amc.positions[:, idx] - amc.positions[:, idx][:, :1]
    s = np.linalg.norm(q, axis=-1).mean() / np.linalg.norm(p, axis=-1).mean()
    assert abs(s - 1) < 0.01  # 2.54 / 0.45 cm per CMU unit and the cm unit found
    assert np.linalg.norm(p * s - q, axis=-1).mean() < 0.005
    # world rotations of the limb bones: the same pose gives the same rotation (median 0.2 degrees
    # measured; 129 degrees for the arms with the rest-pose alignment alone: MotionBuilder rolls them)
    from motion_index.io_amc.rotations import quat_angle
    limbs = [cn.JOINTS.index(j) for j in ("lfemur", "rfemur", "ltibia", "rtibia", "lhumerus", "rhumerus",
                                          "lradius", "rradius")]
    ang = np.degrees(quat_angle(cm.world[:, limbs], amc.world[:, idx][:, limbs]))
    assert np.median(ang) < 2
    # dof rotations of every joint but the hands (what pca_svd and ppca model): median 0.0 measured
    body = [cn.JOINTS.index(j) for j in cn.JOINTS[1:] if not any(k in j for k in ("wrist", "hand", "fing", "thumb"))]
    assert np.median(np.degrees(quat_angle(cm.local[:, body], amc.local[:, idx][:, body]))) < 1


@needs_data
def test_cgspeed_bvh_bone_directions_agree_with_amc_after_the_tpose_frame():
    """NN_TT.bvh uses one generic skeleton: compare bone directions (skeleton-free) and the root path."""
    from motion_index.io_amc.clip import load_clip
    from motion_index.indexers.motion_data import motion_data
    J = cn.JOINTS
    for clip in ["07_01", "07_05", "02_01"]:
        cm = canonical_motion(read_bvh(os.path.join(DATA, "bvh", clip + ".bvh")))
        assert cm.dropped_first and cm.frame_map[0] == 2 and cm.unit == "cm"
        amc = motion_data(load_clip(os.path.join(DATA, "asfamc", clip[:2], clip + ".amc")), fps=120)
        idx = [amc.joint_names.index(j) for j in J]
        n = min(len(cm.positions), amc.frame_count)
        p, q = cm.positions[10:n], amc.positions[10:n][:, idx]  # the file blends out of its T-pose
        # row k is file frame k + 2 = AMC frame k + 1 (frame 1 was the T-pose)
        for a, b in [("lfemur", "ltibia"), ("rfemur", "rtibia"), ("root", "thorax"), ("lclavicle", "lhumerus")]:
            u, v = p[:, J.index(b)] - p[:, J.index(a)], q[:, J.index(b)] - q[:, J.index(a)]
            cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
            assert np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))) < 10, (clip, a, b)
        # the root path: within 5 cm of the AMC's once the constant pelvis offset of the generic
        # skeleton is removed (measured 1.9-2.2 cm median), path length within 5 % (measured 1 %)
        d = p[:, 0] - q[:, 0]
        assert np.median(np.linalg.norm(d - d.mean(axis=0), axis=-1)) < 0.05, clip
        walk = np.linalg.norm(np.diff(q[:, 0, :2], axis=0), axis=-1).sum()
        walk_b = np.linalg.norm(np.diff(p[:, 0, :2], axis=0), axis=-1).sum()
        assert abs(walk_b / walk - 1) < 0.05, clip
        # world rotations of the limb bones (same pose, other skeleton): median within 12 degrees
        # (measured 6.4-7.1); before the hinge-plane twist the femur was 33 degrees off
        from motion_index.io_amc.rotations import quat_angle
        limbs = [J.index(j) for j in ("lfemur", "rfemur", "ltibia", "rtibia", "lhumerus", "rhumerus")]
        ang = np.degrees(quat_angle(cm.world[10:n][:, limbs], amc.world[10:n][:, idx][:, limbs]))
        assert np.median(ang) < 12, clip


# --- library ------------------------------------------------------------------------------------

@needs_data
def test_mixed_library_scans_bvh_beside_amc_and_qualifies_clashing_stems(tmp_path):
    from motion_index.indexers.library.index import LibraryIndex, scan
    lib = tmp_path / "lib"
    (lib / "amc").mkdir(parents=True)
    (lib / "bvh").mkdir()
    for f in ("07.asf", "07_01.amc", "07_02.amc"):
        shutil.copy(os.path.join(DATA, "asfamc", "07", f), lib / "amc" / f)
    shutil.copy(os.path.join(DATA, "bvh", "07_01.bvh"), lib / "bvh" / "07_01.bvh")
    shutil.copy(os.path.join(DATA, "bvh", "07_01.bvh"), lib / "amc" / "07_01.bvh")
    write("bandai", lib / "bvh" / "synthetic_bandai.bvh")
    clips, skipped = scan(str(lib))
    ids = sorted(c.clip for c in clips)
    # a stem used by several files: each gets its relative path, with the extension when an .amc and
    # a .bvh share folder and stem
    assert ids == ["07_02", "amc/07_01.amc", "amc/07_01.bvh", "bvh/07_01", "synthetic_bandai"] and not skipped
    from motion_index.indexers import technique, load_all
    load_all()
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    report = index.update([technique("dtw_3d")], workers=1)
    assert report.clips == 5 and not report.skipped
    # a BVH path as the query: its AMC twin ranks first among the AMC clips
    matches = index.search(os.path.join(DATA, "bvh", "07_01.bvh"), technique("dtw_3d"), top=None, workers=1)
    amc_only = [m.clip for m in matches if m.clip in ("amc/07_01.amc", "07_02")]
    assert amc_only[0] == "amc/07_01.amc"
    # the reader/table version is part of a BVH clip's content hash: bumping it recomputes BVH clips only
    import motion_index.indexers.library.index as ix
    old = ix.BVH_READER_VERSION
    try:
        ix.BVH_READER_VERSION = old + 1
        again = LibraryIndex(str(lib), cache=str(tmp_path / "cache")).update([technique("dtw_3d")], workers=1)
    finally:
        ix.BVH_READER_VERSION = old
    assert sorted(again.computed) == ["amc/07_01.bvh", "bvh/07_01", "synthetic_bandai"]


def test_zero_channel_joint_and_blender(tmp_path):
    """A joint with ``CHANNELS 0`` (a fixed joint, like CMU's hip joints) sits at its OFFSET."""
    text = SMALL.replace("\tJOINT a\r\n\t{\r\n\t\tOFFSET 0 10 0\r\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation",
                         "\tJOINT a\r\n\t{\r\n\t\tOFFSET 0 10 0\r\n\t\tCHANNELS 0")
    path = tmp_path / "fixed.bvh"
    path.write_text(text + "0 1 2 90 0 0\r\n1 1 1 0 0 30\r\n", newline="")
    b = read_bvh(path)
    assert b.joints[1].channels == () and b.motion.shape == (2, 6)
    _, heads = forward_kinematics(b)
    np.testing.assert_allclose(heads[0, 1], [-10, 1, 2], atol=1e-9)
    ref = _blender_heads(path, [1, 2], 1.0)
    mine = heads @ Y_UP_TO_Z_UP.T
    for f in (1, 2):
        assert np.abs(ref[f]["a"] - mine[f - 1, 1]).max() < 1e-4


def _names_only(pairs):
    """A skeleton from (name, parent name) pairs (offsets do not matter for the mapping)."""
    from motion_index.io_amc.bvh import Bvh, BvhJoint
    index, joints = {}, []
    for name, parent in pairs:
        p = index[parent] if parent else -1
        joints.append(BvhJoint(name, p, np.array([0.0, 1.0, 0.0]), ()))
        if p >= 0:
            joints[p].children.append(len(joints) - 1)
        index[name] = len(joints) - 1
    return Bvh("names.bvh", joints, 1 / 120, np.zeros((0, 0)))


def _chain(*names, parent=None):
    out = []
    for n in names:
        out.append((n, parent))
        parent = n
    return out


@pytest.mark.parametrize("pairs,want", [
    # cgspeed's MotionBuilder-friendly CMU conversion
    (_chain("Hips") + _chain("LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", parent="Hips")
     + _chain("RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", parent="Hips")
     + _chain("LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", parent="Hips")
     + _chain("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", parent="Spine1")
     + _chain("LThumb", parent="LeftHand")
     + _chain("RightShoulder", "RightArm", "RightForeArm", "RightHand", parent="Spine1"),
     {"root": "Hips", "lhipjoint": "LHipJoint", "lfemur": "LeftUpLeg", "ltibia": "LeftLeg", "lfoot": "LeftFoot",
      "ltoes": "LeftToeBase", "lowerback": "LowerBack", "upperback": "Spine", "thorax": "Spine1",
      "lowerneck": "Neck", "upperneck": "Neck1", "head": "Head", "lclavicle": "LeftShoulder",
      "lhumerus": "LeftArm", "lradius": "LeftForeArm", "lwrist": "LeftHand", "lhand": "LeftFingerBase",
      "lfingers": "LeftHandIndex1", "lthumb": "LThumb", "rwrist": "RightHand"}),
    # LAFAN1 / Mixamo-like without a namespace: three spine joints, the arms on the last
    (_chain("Hips") + _chain("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", parent="Hips")
     + _chain("RightUpLeg", "RightLeg", "RightFoot", "RightToe", parent="Hips")
     + _chain("Spine", "Spine1", "Spine2", "Neck", "Head", parent="Hips")
     + _chain("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", parent="Spine2")
     + _chain("RightShoulder", "RightArm", "RightForeArm", "RightHand", parent="Spine2"),
     {"root": "Hips", "lfemur": "LeftUpLeg", "ltoes": "LeftToe", "lowerback": "Spine", "upperback": "Spine1",
      "thorax": "Spine2", "lowerneck": "Neck", "head": "Head", "lclavicle": "LeftShoulder", "rhumerus": "RightArm"}),
])
def test_name_table_structure(pairs, want):
    b = _names_only(pairs)
    got = {c: b.joints[j].name for c, j in map_skeleton(b).joints.items()}
    for c, name in want.items():
        assert got.get(c) == name, (c, got)


@needs_data
@pytest.mark.parametrize("name", ["dtw_3d", "dtw_quat"])
def test_lower_body_bvh_query_is_searched_on_the_joints_it_has(tmp_path, linked_library, name):
    """16_15_imusim-legs-only.bvh has no upper body (placed at rest, ``MotionData.absent``): a DTW
    search without a body part uses the default joints it has, and finds its AMC twin, where the
    whole-body search put it at rank 41 (bench/bvh_twins.py before the change)."""
    from motion_index.indexers import technique
    from motion_index.indexers.library.index import LibraryIndex
    lib = linked_library(tmp_path / "lib", ["16_15", "35_01", "35_16", "07_01", "09_06"])
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    query = index.query(os.path.join(DATA, "bvh", "16_15_imusim-legs-only.bvh"))
    assert {"thorax", "lhumerus", "head"} <= set(query.data.absent)
    assert not {"lfemur", "rtibia", "root"} & set(query.data.absent)
    tech = technique(name)
    got = index.search(query, tech, top=None)
    assert got[0].clip == "16_15"
    legs = [j for j in tech.default_joints if j not in query.data.absent]
    same = index.search(query, tech, top=None, joints=legs)
    assert [(m.clip, m.score) for m in got] == [(m.clip, m.score) for m in same]
    # an AMC query has every joint measured: nothing is dropped
    amc = index.query("35_01")
    assert amc.data.absent == ()
    index.close()


@needs_data
def test_a_lower_body_query_keeps_its_prepared_state_across_searches(tmp_path, linked_library):
    """The index prepares (and keeps) the state for the joints the search will use: before, a
    legs-only query's state was prepared for all joints and the search made its own again, twice,
    on every search (1.7 to 2.4 s a search on the 95 clips against 0.2 s). The ranking is the
    technique's own over the plain entries."""
    from motion_index.indexers import technique
    from motion_index.indexers.library.index import LibraryIndex
    lib = linked_library(tmp_path / "lib", ["16_15", "35_01", "07_01", "09_06"])
    index = LibraryIndex(str(lib), cache=str(tmp_path / "cache"))
    tech = technique("dtw_3d")
    entries = index.entries(tech)
    query = index.query(os.path.join(DATA, "bvh", "16_15_imusim-legs-only.bvh"))
    calls = []
    real = tech.prepare
    tech.prepare = lambda *a, **k: calls.append(1) or real(*a, **k)
    got = [[(m.clip, m.score, m.start, m.end) for m in index.search(query, tech, top=3, entries=entries)]
           for _ in range(3)]
    assert len(calls) == 1 and got[0] == got[1] == got[2]
    del tech.prepare
    plain = technique("dtw_3d").search(query, entries, top=3)
    assert got[0] == [(m.clip, m.score, m.start, m.end) for m in plain]
    index.close()


@pytest.mark.parametrize("above", ["Root", "Bip01"])
def test_a_joint_named_like_the_pelvis_above_the_hips_is_not_taken_for_the_pelvis(cmu, tmp_path, above):
    """Game-engine exports put a floor-level "Root" above the hips; with the hips' motion under it,
    the canonical motion is the original file's (before, "Root" was taken as the pelvis: the body
    stood with its pelvis on the floor)."""
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1")
    head, motion = text.split("MOTION", 1)
    body = head.replace("HIERARCHY\n", "", 1).replace("ROOT hip", "JOINT hip", 1)
    wrapped = (f"HIERARCHY\nROOT {above}\n{{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition "
               "Zrotation Yrotation Xrotation\n" + body + "}\n")
    lines = motion.strip("\n").split("\n")
    rows = [("0 0 0 0 0 0 " + s) if i >= 2 and s.strip() else s for i, s in enumerate(lines)]
    path = tmp_path / "wrapped.bvh"
    path.write_text(wrapped + "MOTION\n" + "\n".join(rows) + "\n", encoding="latin-1")
    original = canonical_motion(read_bvh(cmu / "bvh" / "07_01.bvh"))
    got = canonical_motion(read_bvh(path))
    assert got.mapping.joints["root"] != 0 and above in [j for j in got.mapping.ignored]
    assert got.unit == original.unit and np.abs(got.positions - original.positions).max() < 1e-9


def test_a_neck_chain_without_a_head_joint_keeps_the_head_at_its_tip(cmu, tmp_path):
    """Neck -> Neck2 with no joint named like the head (as video-to-BVH tools write it): the neck
    joints are the neck and the chain's tip is the head, where the same file with its joint named
    "head" puts it (before, neck and head were dropped and the head sat on the chest)."""
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1")
    path = tmp_path / "headless.bvh"
    path.write_text(text.replace("JOINT head", "JOINT neck2", 1), encoding="latin-1")
    original = canonical_motion(read_bvh(cmu / "bvh" / "07_01.bvh"))
    got = canonical_motion(read_bvh(path))
    names = [j.name for j in read_bvh(path).joints]
    assert got.mapping.joints["lowerneck"] == names.index("neck")
    assert got.mapping.joints["upperneck"] == names.index("neck2")
    head, thorax = cn.JOINTS.index("head"), cn.JOINTS.index("thorax")
    assert np.abs(got.positions[:, head] - original.positions[:, head]).max() < 1e-9
    assert np.linalg.norm(got.positions[:, head] - got.positions[:, thorax], axis=1).min() > 0.1


def _edited_motion(text, edit):
    """``text`` with ``edit(values)`` applied to every motion line's numbers (a list of floats)."""
    head, motion = text.split("MOTION", 1)
    lines = motion.strip("\n").split("\n")
    rows = [" ".join(f"{v:.6f}" for v in edit([float(x) for x in s.split()])) if i >= 2 and s.strip() else s
            for i, s in enumerate(lines)]
    return head + "MOTION\n" + "\n".join(rows) + "\n"


def test_a_skeleton_no_unit_makes_person_sized_or_lying_down_is_read_with_a_warning(cmu, tmp_path):
    """In decimetres (no unit of m, cm, mm, inch makes a person of it) or upside down (no axis
    is up): read as before, with a warning the CLI and the build report show; the original file
    gives none."""
    import re
    import warnings
    from motion_index.io_amc.errors import SkeletonWarning
    src = cmu / "bvh" / "07_01.bvh"
    text = src.read_text(encoding="latin-1")
    unit = canonical_motion(read_bvh(src)).unit
    k = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}[unit] / 0.1      # file units -> decimetres
    scaled = re.sub(r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)",
                    lambda m: "OFFSET " + " ".join(f"{float(v) * k:.6f}" for v in m.groups()), text)
    scaled = _edited_motion(scaled, lambda v: [x * k for x in v[:3]] + v[3:])
    lying = _edited_motion(text, lambda v: v[:5] + [v[5] + 180.0] + v[6:])   # the root's Xrotation: upside down
    for name, body, words in (("dm", scaled, "far from a person's"), ("lying", lying, "from upright")):
        path = tmp_path / f"{name}.bvh"
        path.write_text(body, encoding="latin-1")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = canonical_motion(read_bvh(path))
        assert any(issubclass(w.category, SkeletonWarning) and words in str(w.message) for w in caught), name
        assert len(got.warnings) == 1 and words in got.warnings[0] and str(path) in got.warnings[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", SkeletonWarning)
        assert not canonical_motion(read_bvh(src)).warnings
    from motion_index.indexers import technique
    from motion_index.indexers.library.index import LibraryIndex
    cache = tmp_path.parent / (tmp_path.name + "-cache")
    report = LibraryIndex(tmp_path, cache=cache).update([technique("features")], workers=1)
    assert sum("far from a person's" in w for w in report.warnings) == 1
    assert sum("from upright" in w for w in report.warnings) == 1
    # a later session's build reuses the clips and still lists their warnings; a clip edited so
    # that it no longer warns loses its warning
    again = LibraryIndex(tmp_path, cache=cache).update([technique("features")], workers=1)
    assert not again.computed and sorted(again.warnings) == sorted(report.warnings)
    (tmp_path / "lying.bvh").write_text(text, encoding="latin-1")
    third = LibraryIndex(tmp_path, cache=cache).update([technique("features")], workers=1)
    assert third.computed == ["lying"] and not any("from upright" in w for w in third.warnings)
    assert sum("far from a person's" in w for w in third.warnings) == 1
    assert not any("from upright" in w for w in LibraryIndex(tmp_path, cache=cache).update(
        [technique("features")], workers=1).warnings)
    import sqlite3                         # damaged rows (deep nesting, not a list) lose only their warning
    with sqlite3.connect(cache / "catalogue.sqlite") as db:
        db.execute("UPDATE notes SET notes=?", ("[" * 100000 + "]" * 100000,))
    assert not LibraryIndex(tmp_path, cache=cache).update([technique("features")], workers=1).warnings
    with sqlite3.connect(cache / "catalogue.sqlite") as db:
        db.execute("UPDATE notes SET notes=?", ('{"a": 1}',))
    assert not LibraryIndex(tmp_path, cache=cache).update([technique("features")], workers=1).warnings


@pytest.mark.parametrize("turn, axis", [("0 0 0 0 0 90", "+Z"), ("0 0 0 0 0 -90", "-Z"), ("0 0 0 -90 0 0", "+X")])
def test_a_z_up_file_is_turned_upright_with_a_warning(cmu, tmp_path, turn, axis):
    """07_01.bvh under a root that turns the whole figure (its up along +Z, -Z or +X, as a Z-up
    exporter writes it) reads back as the original, to 1e-9 m, with a warning naming the axis;
    the original Y-up file is not turned."""
    import warnings
    from motion_index.io_amc.errors import SkeletonWarning
    text = (cmu / "bvh" / "07_01.bvh").read_text(encoding="latin-1")
    head, motion = text.split("MOTION", 1)
    body = "\n".join("  " + s for s in head.split("HIERARCHY", 1)[1].strip("\n").split("\n"))
    wrapped = ("HIERARCHY\nROOT World\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition "
               "Zrotation Yrotation Xrotation\n" + body.replace("ROOT", "JOINT", 1) + "\n}\n")
    lines = motion.strip("\n").split("\n")
    rows = [(turn + " " + s) if i >= 2 and s.strip() else s for i, s in enumerate(lines)]
    path = tmp_path / "zup.bvh"
    path.write_text(wrapped + "MOTION\n" + "\n".join(rows) + "\n", encoding="latin-1")
    original = canonical_motion(read_bvh(cmu / "bvh" / "07_01.bvh"))
    assert not original.warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = canonical_motion(read_bvh(path))
    assert any(issubclass(w.category, SkeletonWarning) for w in caught)
    assert len(got.warnings) == 1 and f"along the file's {axis} axis" in got.warnings[0], got.warnings
    assert np.abs(got.positions - original.positions).max() < 1e-9
    assert np.abs(np.abs(np.sum(got.world * original.world, axis=-1)) - 1).max() < 1e-9


@pytest.mark.parametrize("name", ["07_01.bvh", "16_15_imusim-mb75.bvh"])
def test_a_file_written_z_up_reads_as_its_y_up_original(cmu, tmp_path, name):
    """The same motion written natively Z-up (every OFFSET turned by +90 degrees about X, the
    channels relabelled Y <-> Z with Z negated, which conjugates every rotation by that turn) gives
    the original's positions, world and local rotations (its rest pose lies too, and is aligned as
    the original's is)."""
    import re
    src = cmu / "bvh" / name
    text = src.read_text(encoding="latin-1")
    head, motion = text.split("MOTION", 1)
    head = re.sub(r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)",
                  lambda m: f"OFFSET {m.group(1)} {-float(m.group(3)):.6f} {m.group(2)}", head)
    negate, column = [], [0]   # the motion columns of Z channels (negated), counted over the hierarchy

    def relabel(m):
        out = []
        for ch in m.group(2).split():
            if ch[0] == "Z":
                negate.append(column[0])
            out.append({"X": "X", "Y": "Z", "Z": "Y"}[ch[0]] + ch[1:])
            column[0] += 1
        return f"CHANNELS {m.group(1)} " + " ".join(out)
    head = re.sub(r"CHANNELS\s+(\d+)\s+([^\n]+)", relabel, head)
    lines = motion.strip("\n").split("\n")
    rows = [" ".join(f"{-float(v) if i in negate else float(v):.6f}" for i, v in enumerate(s.split()))
            for s in lines[2:] if s.strip()]
    path = tmp_path / "native_zup.bvh"
    path.write_text(head + "MOTION\n" + lines[0] + "\n" + lines[1] + "\n" + "\n".join(rows) + "\n", encoding="latin-1")
    from motion_index.io_amc.errors import SkeletonWarning
    original = canonical_motion(read_bvh(src))
    with pytest.warns(SkeletonWarning, match=r"along the file's \+Z axis"):
        got = canonical_motion(read_bvh(path))
    assert got.up == "+Z" and original.up == "+Y"
    assert np.abs(got.positions - original.positions).max() < 1e-6
    for a, b in ((got.world, original.world), (got.local, original.local)):
        assert np.abs(np.abs(np.sum(a * b, axis=-1)) - 1).max() < 1e-9


# --- names of other tools: prefixes, OptiTrack, zero-padded numbers -----------------------------

def _renamed(src, dst, rename):
    """``src`` with every ROOT/JOINT name passed through ``rename`` (motion and offsets untouched)."""
    import re
    text = src.read_text(encoding="latin-1")
    text = re.sub(r"^(\s*(?:ROOT|JOINT)[ \t]+)([^\r\n]+?)([ \t]*\r?)$", lambda m: m.group(1) + rename(m.group(2)) + m.group(3),
                  text, flags=re.M)
    dst.write_text(text, encoding="latin-1")
    return dst


@pytest.mark.parametrize("prefix", ["Character1_", "Bip001 ", "Armature|", "Skeleton_", "CC_Base_"])
@pytest.mark.parametrize("name", ["bvh/07_01.bvh", "bvh/16_15_imusim-mb75.bvh",
                                  "bvh-other/bandai2/dataset-2_walk_active_018.bvh"])
def test_a_prefix_on_every_joint_name_maps_as_the_plain_names(cmu, tmp_path, prefix, name):
    """MotionBuilder's HumanIK names (Character1_Hips), 3ds Max's default biped (Bip001 Pelvis),
    a Blender/Maya path (Armature|Hips), OptiTrack's asset name (Skeleton_Hip): the same joints as
    the file's own names, so the same positions (these files were refused as unknown skeletons).
    The root keeps its plain name in one variant (a reference root above the character)."""
    src = cmu / name
    plain = read_bvh(src)
    original = canonical_motion(plain)
    for keep_root in (False, True):
        path = _renamed(src, tmp_path / "prefixed.bvh",
                        lambda n: n if keep_root and n == plain.joints[0].name else prefix + n)
        b = read_bvh(path)
        got = canonical_motion(b)
        names = {j.name for j in b.joints}
        assert {c: (prefix + n if prefix + n in names else n) for c, n in
                ((c, plain.joints[j].name) for c, j in original.mapping.joints.items())} == \
            {c: b.joints[j].name for c, j in got.mapping.joints.items()}
        assert np.abs(got.positions - original.positions).max() < 1e-12


def test_a_side_prefix_shared_by_most_joints_is_not_taken_off():
    """L_/R_ names: the side is no prefix to take off, even when one side has most of the joints."""
    pairs = (_chain("Hips") + _chain("L_Thigh", "L_Shin", "L_Foot", "L_Toe", parent="Hips")
             + _chain("R_Thigh", "R_Shin", parent="Hips") + _chain("Chest", parent="Hips")
             + _chain("L_Collar", "L_UpperArm", "L_ForeArm", "L_Hand", parent="Chest"))
    got = {c: j for c, j in map_skeleton(_names_only(pairs)).joints.items()}
    assert cn.shared_prefix([n for n, _ in pairs]) == ""
    assert {"lfemur", "ltibia", "lfoot", "ltoes", "rfemur", "rtibia", "lhumerus", "lradius"} <= set(got)


@needs_data
@pytest.mark.parametrize("names", [
    # OptiTrack Motive: Ab, LUArm, LFArm (the elbow was put on the line from shoulder to hand)
    {"hip": "Hip", "abdomen": "Ab", "chest": "Chest", "neck": "Neck", "head": "Head", "lCollar": "LShoulder",
     "lShldr": "LUArm", "lForeArm": "LFArm", "lHand": "LHand", "lThigh": "LThigh", "lShin": "LShin",
     "lFoot": "LFoot", "lThumb1": "LThumb1", "rCollar": "RShoulder", "rShldr": "RUArm", "rForeArm": "RFArm",
     "rHand": "RHand", "rThigh": "RThigh", "rShin": "RShin", "rFoot": "RFoot", "rThumb1": "RThumb1"},
    # Unreal's mannequin and Rigify: zero-padded numbers (spine_01, thumb_01_l, thumb.01.L)
    {"hip": "pelvis", "abdomen": "spine_01", "chest": "spine_03", "neck": "neck_01", "head": "head",
     "lCollar": "clavicle_l", "lShldr": "upperarm_l", "lForeArm": "lowerarm_l", "lHand": "hand_l",
     "lThigh": "thigh_l", "lShin": "calf_l", "lFoot": "foot_l", "lThumb1": "thumb_01_l", "rCollar": "clavicle_r",
     "rShldr": "upperarm_r", "rForeArm": "lowerarm_r", "rHand": "hand_r", "rThigh": "thigh_r", "rShin": "calf_r",
     "rFoot": "foot_r", "rThumb1": "thumb.01.R"},
])
def test_optitrack_and_zero_padded_names_map_every_joint_of_the_original(tmp_path, names):
    """07_01.bvh with its Daz joints renamed: the same canonical joints from the same source
    joints (written out by hand: the Daz names' own mapping), so the same positions."""
    src = os.path.join(DATA, "bvh", "07_01.bvh")
    import pathlib
    path = _renamed(pathlib.Path(src), tmp_path / "renamed.bvh", lambda n: names.get(n, n))
    want = {"root": "hip", "lowerback": "abdomen", "thorax": "chest", "lowerneck": "neck", "head": "head"}
    for s in "lr":
        want.update({f"{s}clavicle": f"{s}Collar", f"{s}humerus": f"{s}Shldr", f"{s}radius": f"{s}ForeArm",
                     f"{s}wrist": f"{s}Hand", f"{s}femur": f"{s}Thigh", f"{s}tibia": f"{s}Shin",
                     f"{s}foot": f"{s}Foot", f"{s}thumb": f"{s}Thumb1"})
    got = canonical_motion(read_bvh(path))
    joints = read_bvh(path).joints
    assert {c: joints[j].name for c, j in got.mapping.joints.items()} == {c: names.get(n, n) for c, n in want.items()}
    original = canonical_motion(read_bvh(src))
    assert np.abs(got.positions - original.positions).max() < 1e-12
