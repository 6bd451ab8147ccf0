"""The library index: a folder of clips, their per-technique features in an on-disk cache, and search."""

from .index import (LibraryError, LibraryIndex, BuildReport, default_cache_dir, scan)  # noqa: F401
