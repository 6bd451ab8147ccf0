"""The indexing techniques, their features, the library index and its cache. No bpy here."""

from .base import Match, Query, Technique, TECHNIQUES, technique, register

__all__ = ["Match", "Query", "Technique", "TECHNIQUES", "technique", "register", "load_all", "names", "MODULES"]

# The technique modules, in the order their techniques are listed.
MODULES = ("segmentation.pca_svd", "segmentation.ppca", "relational.features", "dtw.dtw_quat", "dtw.dtw_3d",
           "fusion")


def load_all():
    """Import every technique module present so each registers itself."""
    import importlib
    for name in MODULES:
        try:
            importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise


def names():
    """Every registered technique's name: the built-in ones in MODULES order, then any others."""
    load_all()
    by_module = {cls.__module__.split(".indexers.", 1)[-1]: n for n, cls in TECHNIQUES.items()}
    known = [by_module[m] for m in MODULES if m in by_module]
    return known + sorted(n for n in TECHNIQUES if n not in known)
