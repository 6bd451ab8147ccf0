"""Rest-pose geometry of an ASF skeleton and the CMU (Y-up) to Blender (Z-up) conversion."""

import numpy as np

from .rotations import euler_matrix

# The BVH importer's default axis conversion (forward -Z, up Y): (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


class Rest:
    """Arrays over joints: index 0 is the root, index i + 1 is ``skeleton.bones[i]``.

    ``parents[j]`` is the parent joint (-1 for the root), ``axes[j]`` the C matrix of the joint's
    axis frame, ``offsets[j]`` length x direction (CMU units, Y-up), ``heads``/``tails`` rest
    positions of each joint's start and end (the root's head and tail are its position).
    """

    def __init__(self, skeleton):
        bones = skeleton.bones
        self.skeleton = skeleton
        self.names = ["root"] + [b.name for b in bones]
        n = len(self.names)
        index = {name: j for j, name in enumerate(self.names)}
        self.index = index
        self.parents = np.array([-1] + [index[b.parent] for b in bones], dtype=np.int64)
        self.axes = np.empty((n, 3, 3))
        self.axes[0] = euler_matrix(skeleton.root_orientation, skeleton.root_axis)
        self.offsets = np.zeros((n, 3))
        for j, b in enumerate(bones, start=1):
            self.axes[j] = euler_matrix(b.axis, b.axis_order)
            self.offsets[j] = b.length * np.asarray(b.direction, dtype=np.float64)
        self.tails = np.zeros((n, 3))
        self.tails[0] = skeleton.root_position
        for j in range(1, n):
            self.tails[j] = self.tails[self.parents[j]] + self.offsets[j]
        self.heads = self.tails.copy()
        self.heads[1:] = self.tails[self.parents[1:]]
        self.dofs = [tuple(d for d in skeleton.root_order if d.startswith("r"))] + [
            tuple(d for d in b.dof if d.startswith("r")) for b in bones]

    def __len__(self):
        return len(self.names)
