"""Arrays computed from a query's motion, kept while one search runs: the DTW searches rescore
about 30 candidate clips, and each rescoring would otherwise redraw the query (dtw_3d: its limbs,
its ground and its clouds; dtw_quat: its joint rotations)."""

import contextlib
import threading

import numpy as np

_SEARCH = threading.local()  # per thread: {key: (query motion, array)} while a search runs


@contextlib.contextmanager
def one_search():
    """While a search runs (in this thread), the arrays computed from its query's motion are kept
    (read-only) and reused. Nested scopes share the outer one (a fusion's member searches share
    the fusion's). Outside any, nothing is kept, so a query edited between searches is always
    computed afresh."""
    outer = getattr(_SEARCH, "items", None)
    if outer is None:
        _SEARCH.items = {}
    try:
        yield
    finally:
        if outer is None:
            _SEARCH.items = None


def kept(tech, qdata, key, make):
    """``make()`` for (technique, query motion, key), once per :func:`one_search` scope."""
    items = getattr(_SEARCH, "items", None)
    if items is None:
        return make()
    k = (id(tech), id(qdata)) + tuple(key)
    hit = items.get(k)
    if hit is not None and hit[0] is qdata and hit[1] is tech:
        return hit[2]
    value = np.asarray(make())
    value.setflags(write=False)
    items[k] = (qdata, tech, value)
    return value
