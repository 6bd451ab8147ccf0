"""The skeleton of a motion file that may be a symlink: the ASF beside the file it points to.

A CMU library laid out by linking (``mine/07/jump.amc -> cmu/09/09_06.amc``) must read each motion
with its own subject's skeleton, not with whatever ASF sits beside the link.
"""

import os

from .clip import find_asf
from .errors import AcclaimError


def own_asf(amc_path, listings=None):
    """The ASF for ``amc_path``: for a symlink the one beside its target when there is one, else
    (and for plain files) the one :func:`find_asf` finds for the path itself (``listings`` as there)."""
    real = os.path.realpath(amc_path)
    if real != os.path.abspath(amc_path):
        try:
            return find_asf(real, listings)
        except AcclaimError:
            pass
    return find_asf(amc_path, listings)
