"""The indexing techniques, their features, the library index and its cache. No bpy here.

Sub-packages: ``segmentation`` (PCA-SVD, PPCA), ``relational`` (Müller's features, inverted lists),
``dtw`` (DTW-Quat, DTW-3D and their kernels), ``library`` (the index and its cache), ``evaluation``
(measures and the report); ``fusion`` fuses techniques' rankings."""

from .base import Match, Query, Technique
from .registry import DEFAULT_TECHNIQUE, MODULES, TECHNIQUES, load_all, names, register, technique

__all__ = ["Match", "Query", "Technique", "TECHNIQUES", "technique", "register", "load_all", "names", "MODULES",
           "DEFAULT_TECHNIQUE"]
