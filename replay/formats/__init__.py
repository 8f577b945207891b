"""Motion files: the BVH and ASF/AMC readers (and the BVH writer), and opening a file by its
extension (:func:`~replay.formats.load.load_motion`)."""
