"""Motion Index: import, index and search CMU motion capture in Blender."""
