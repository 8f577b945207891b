"""Keyframe quality: reconstruction error and coverage, every method against the exact optimum on a
clip or a list of files, typed results, the tables and the figure of ``kfm evaluate``."""
