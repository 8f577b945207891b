"""The Rerun view: the sink that logs what the monitor sees, the viewer processes and recordings,
and ``kfm compare``'s recording."""
