"""How the canonical joints of ../shared/cmu/bvh agree with the AMC clips they were converted from.

    python bench/bvh_agreement.py [--data ../shared/cmu]
    python bench/bvh_agreement.py --proportions      # dtw_3d's clouds under each proportions option

Per BVH file with an AMC twin: the unit found, whether the T-pose frame was left out, the body-size
scale that best maps its root-relative joint positions onto the AMC's, the mean joint position error
after that scale (meters), the median distance of the root from the AMC root once their mean offset
is removed (meters, no scaling: both are in meters), the ratio of root path lengths (ground plane), the median angle between bone directions
(thigh, shin, spine, upper arm, forearm) and the median angle between world rotations (femur, tibia,
humerus, radius) and dof rotations (all joints but root and hands). Frames 1-10 after the T-pose are
left out (the NN_TT files blend out of their T-pose over the first frames).

``--proportions``: per file, the mean distance (meters) between the BVH's and the AMC's dtw_3d
point clouds (its 18 joints, aligned about the vertical and on the ground) frame by frame, under
each of dtw_3d's ``proportions`` options, and the mean over the files (03_xx, whose converted root
sits 0.48 m lower than the AMC's, reported but left out of the mean).
"""

import argparse
import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from motion_index.io_amc import canonical as cn  # noqa: E402
from motion_index.io_amc.bvh import read_bvh  # noqa: E402
from motion_index.io_amc.bvh_canonical import canonical_motion  # noqa: E402
from motion_index.io_amc.clip import load_clip  # noqa: E402
from motion_index.io_amc.rotations import quat_angle  # noqa: E402
from motion_index.indexers.motion_data import motion_data  # noqa: E402

J = cn.JOINTS
BONES = [("lfemur", "ltibia"), ("rfemur", "rtibia"), ("lhipjoint", "lfemur"), ("root", "thorax"),
         ("lclavicle", "lhumerus"), ("lhumerus", "lradius")]
ROT = ["lfemur", "rfemur", "ltibia", "rtibia", "lhumerus", "rhumerus", "lradius", "rradius"]
LOCAL = [j for j in J[1:] if not any(k in j for k in ("wrist", "hand", "fingers", "thumb"))]


def compare(bvh_path, amc_path):
    cm = canonical_motion(read_bvh(bvh_path))
    amc = motion_data(load_clip(amc_path), fps=cm.fps)
    idx = [amc.joint_names.index(j) for j in J]
    # row k is file frame frame_map[k]: AMC frame k + 1 when the T-pose frame 1 was left out
    n = min(len(cm.positions), amc.frame_count) - 10
    P, W, L = cm.positions[10:n], cm.world[10:n], cm.local[10:n]
    Q, V, M = amc.positions[:, idx][10:n], amc.world[:, idx][10:n], amc.local[:, idx][10:n]
    p, q = P - P[:, :1], Q - Q[:, :1]
    s = np.linalg.norm(q, axis=-1).mean() / np.linalg.norm(p, axis=-1).mean()
    err = np.linalg.norm(p * s - q, axis=-1).mean()
    d = P[:, 0] - Q[:, 0]
    root_dev = float(np.median(np.linalg.norm(d - d.mean(axis=0), axis=-1)))
    walk = np.linalg.norm(np.diff(Q[:, 0, :2], axis=0), axis=-1).sum()
    walk_b = np.linalg.norm(np.diff(P[:, 0, :2], axis=0), axis=-1).sum()
    angles = []
    for a, b in BONES:
        u, v = P[:, J.index(b)] - P[:, J.index(a)], Q[:, J.index(b)] - Q[:, J.index(a)]
        cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        angles.append(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))
    rot = np.degrees(np.median(quat_angle(W[:, [J.index(j) for j in ROT]], V[:, [J.index(j) for j in ROT]])))
    loc = np.degrees(np.median(quat_angle(L[:, [J.index(j) for j in LOCAL]], M[:, [J.index(j) for j in LOCAL]])))
    return cm, s, err, root_dev, walk_b / walk if walk > 0 else float("nan"), angles, rot, loc


def proportions_table(data):
    from motion_index.indexers.dtw.dtw_3d import CLOUD_JOINTS, PROPORTIONS, cloud_distance_f64
    from motion_index.indexers.library.index import load_bvh_data
    names = list(PROPORTIONS)
    print("file", *names, sep="\t")
    sums = {n: [] for n in names}
    for path in sorted(glob.glob(os.path.join(data, "bvh", "*.bvh"))):
        clip = os.path.basename(path)[:5]
        amc = os.path.join(data, "asfamc", clip[:2], clip + ".amc")
        if not os.path.isfile(amc) or not os.path.basename(path)[5:].startswith("."):
            continue
        b = load_bvh_data(path, 30)[1]
        a = motion_data(load_clip(amc), 30)
        n = min(b.frame_count, a.frame_count)
        ib, ia = ([d.joint_names.index(j) for j in CLOUD_JOINTS] for d in (b, a))
        w = np.full(len(CLOUD_JOINTS), 1.0 / len(CLOUD_JOINTS))
        row = []
        for name in names:
            d = np.diag(cloud_distance_f64(PROPORTIONS[name](b)[:n, ib], PROPORTIONS[name](a)[:n, ia], w)).mean()
            row.append(d)
            if not clip.startswith("03"):
                sums[name].append(d)
        print(os.path.basename(path), *[f"{d:.4f}" for d in row], sep="\t")
    print("mean (no 03)", *[f"{np.mean(sums[n]):.4f}" for n in names], sep="\t")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="../shared/cmu")
    ap.add_argument("--proportions", action="store_true", help="dtw_3d's clouds under each proportions option")
    args = ap.parse_args(argv)
    if args.proportions:
        return proportions_table(args.data)
    print("file", "unit", "tpose", "scale", "pos_err_m", "root_dev_m", "root_path", *[f"{a}-{b}" for a, b in BONES],
          "world_rot_deg", "dof_rot_deg", sep="\t")
    for path in sorted(glob.glob(os.path.join(args.data, "bvh", "*.bvh"))):
        clip = os.path.basename(path)[:5]
        amc = os.path.join(args.data, "asfamc", clip[:2], clip + ".amc")
        if not os.path.isfile(amc):
            continue
        cm, s, err, dev, walk, angles, rot, loc = compare(path, amc)
        print(os.path.basename(path), cm.unit, int(cm.dropped_first), f"{s:.3f}", f"{err:.4f}", f"{dev:.4f}",
              f"{walk:.3f}",
              *[f"{a:.1f}" for a in angles], f"{rot:.1f}", f"{loc:.1f}", sep="\t")


if __name__ == "__main__":
    main()
