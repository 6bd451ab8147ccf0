"""Relational features (Müller et al.): the feature sets, F-segments with inverted lists, the technique."""
