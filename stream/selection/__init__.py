"""Offline keyframe selection on a whole motion: the thesis pipeline (clustering), the cosine rule,
the exact optimum and the other reference selectors, and the interpolation they are measured on."""
