"""The indexing techniques, their features, the library index and its cache. No bpy here."""

from .base import Match, Query, Technique, TECHNIQUES, technique, register

__all__ = ["Match", "Query", "Technique", "TECHNIQUES", "technique", "register", "load_all", "MODULES"]

MODULES = ("pca_svd", "ppca", "features", "dtw_quat", "dtw_3d", "fusion")  # also the order listed


def load_all():
    """Import every technique module present so each registers itself."""
    import importlib
    for name in MODULES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
