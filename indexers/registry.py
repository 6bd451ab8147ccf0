"""The technique registry: every technique module registers its class here by name.

``load_all`` imports the built-in technique modules (listed in MODULES, in the order techniques are
listed); ``technique(name, **params)`` makes one. No module of the package imports this one's users."""

import importlib

from ..io_amc.errors import ParameterError

# The technique modules, in the order their techniques are listed.
MODULES = ("segmentation.pca_svd", "segmentation.ppca", "relational.features", "dtw.dtw_quat", "dtw.dtw_3d",
           "fusion")

TECHNIQUES = {}  # name -> Technique subclass

# The technique the panel and ``search`` use unless told otherwise: the best on held-out subject
# folds among those that answer Find Similar and a top-10 query at a million frames in under a
# second (docs/generalisation.md: bench/generalisation.py, bench/find_similar.py, bench/scale.py).
DEFAULT_TECHNIQUE = "dtw_3d"


def register(cls):
    """Class decorator: make ``cls`` known by its ``name``."""
    TECHNIQUES[cls.name] = cls
    return cls


def load_all():
    """Import every technique module present so each registers itself."""
    package = __name__.rpartition(".")[0]
    for name in MODULES:
        try:
            importlib.import_module(f"{package}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{package}.{name}":
                raise


def technique(name, **params):
    """Instantiate a technique by name."""
    load_all()
    try:
        cls = TECHNIQUES[name]
    except KeyError:
        raise ParameterError(f"unknown technique {name!r}; choose from {', '.join(names())}") from None
    return cls(**params)


def names():
    """Every registered technique's name: the built-in ones in MODULES order, then any others."""
    load_all()
    by_module = {cls.__module__.split(".indexers.", 1)[-1]: n for n, cls in TECHNIQUES.items()}
    known = [by_module[m] for m in MODULES if m in by_module]
    return known + sorted(n for n in TECHNIQUES if n not in known)
