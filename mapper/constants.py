"""Tolerances of the mapper, in one documented place (trimesh's constants.py is the model)."""

# A face whose area is below DEGENERATE_AREA_REL × (mean edge length)² is degenerate.
DEGENERATE_AREA_REL = 1e-12

# A mapped face with signed area ≤ FLIP_AREA_ABS is counted as flipped (the issue: "≤ 0").
FLIP_AREA_ABS = 0.0

# Newton iterations of the circle-domain solve stop when the relative energy decrease and the
# step norm both fall below these.
NEWTON_RTOL = 1e-12
NEWTON_STEP_TOL = 1e-10
NEWTON_MAX_ITER = 60
