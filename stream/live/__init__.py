"""The sans-IO live core: typed events, the ports (protocols) adapters implement, the per-stream
processor (online model, frame ring, live selectors) and the monitor that routes decoded messages to
them. No socket, viewer or wall clock here (the clock is passed in)."""
