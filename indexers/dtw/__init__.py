"""Dynamic time warping: the private kernels (``_kernels``), the shared search (``technique``), the
local costs and the two techniques DTW-Quat and DTW-3D. The kernels' public names are re-exported
here, so ``from motion_index.indexers import dtw`` gives ``dtw.dtw``, ``dtw.subsequence_search`` ..."""

from ._kernels import (INF, WEIGHT_FLOOR, WEIGHT_LAG, WEIGHT_SMOOTH, WEIGHTINGS, Blocks, accumulate,  # noqa: F401
                       backtrack, backtrack_banded, bound_operands, bound_query, clip_lower_bounds, dtw,
                       fit_warp_regression, motion_weights, projection_basis, subsequence_search,
                       warp_counts, whole_band, whole_row)
from .technique import DTWTechnique  # noqa: F401
