"""Per-frame pose features (T, J, 3) -> (T, D): LRI coordinates of the bone graph, the Cartesian
baseline, standardisation and PCA. Pure numpy; no selection, clock or I/O."""
