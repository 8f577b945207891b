"""Where things meet on the network: the default endpoints, the ZeroMQ queue bound, and ``HOST:PORT``.

Every endpoint binds or connects on 127.0.0.1 unless the user names another host.
"""

from __future__ import annotations

__all__ = ["DEFAULT_EVENTS", "DEFAULT_ZMQ", "HWM", "parse_host_port"]

#: Where ``kfm monitor`` listens and ``kfm replay`` sends by default.
DEFAULT_ZMQ = "tcp://127.0.0.1:5570"
#: Where ``kfm monitor`` publishes its events by default (``kfm listen`` subscribes there).
DEFAULT_EVENTS = "tcp://127.0.0.1:5571"
#: Messages a ZeroMQ socket queues before a PUB drops (about 60 MB of 31-joint frames).
HWM = 100_000


def parse_host_port(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` -> (host, port); ValueError with the reason."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, not {text!r}") from None
    if not 0 < number < 65536:
        raise ValueError(f"port {number} out of range")
    return host or default_host, number
