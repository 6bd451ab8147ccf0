"""Order-free pose-set scores: how well the query's poses and a clip's poses cover each other,
whatever their order.

DTW asks for the query's poses in the query's order. Clips of one action often hold the same poses
in another order or number (a ballet study, a kata, a climb, a dance), and a DTW score alone ranks
them below a clip that shares only the query's standing start. The pose-set cost is a symmetric
Chamfer distance between the two sets of frames, with the technique's own local cost:

    cost(q, c) = mean_i min_j C[i, j] + mean_j min_i C[i, j]

over frames taken ``POSE_FPS`` times a second (poses 0.13 s apart differ little). It is
standardised like the two-way scores (two_way.py): against the same reference clips of the
library, whole, the query's own clip left out, so ``(cost - mu) / sd`` is in standard deviations
of the query's costs over the references. dtw_3d adds ``poses`` times it to its two-way score
(``poses=0`` turns it off; docs/generalisation.md says how the weight was chosen).
"""

import numpy as np

POSE_FPS = 7.5     # frames a second the sets are taken at


def pose_rows(n, fps):
    """Rows of a clip of ``n`` frames at ``fps`` taken about POSE_FPS times a second."""
    return np.arange(0, n, max(1, int(round(fps / POSE_FPS))))


def set_cost(tech, a, b):
    """The symmetric Chamfer cost between two sides of ``tech`` (``cost_side`` operands)."""
    C = tech.side_cost(a, b)
    return float(C.min(axis=1).mean() + C.min(axis=0).mean())

