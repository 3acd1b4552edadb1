"""Certified Bernstein-polynomial search trajectories.

Array conventions, kept everywhere in this package:

- control points ``cpts``: ``(n + 1, dim)`` for a degree-``n`` curve (``dim`` is
  2 for a planar path, 1 for a scalar polynomial such as V^2);
- normalised times ``s`` in ``[0, 1]``: ``(m,)``; physical times ``t = s * t_f``;
- sampled values: ``(m, dim)``;
- grid values: ``(ny, nx)`` with y rows from ``y_min`` (see ``estimator``).
"""
