"""A Zenoh router in a Python process: the local default, so no ``zenohd`` build is needed.

A zenoh-python session opened in ``router`` mode relays between client sessions (no plugins, no
storage), which is all the LTODO services need on one machine. Docker deployments may use the same
command or a ``zenohd`` built with ``cargo install zenohd --locked``.
"""

from __future__ import annotations

import logging
import signal
import threading

from services.runtime.bus import zenoh_config

log = logging.getLogger(__name__)


def run_router(listen: list[str], connect: list[str] | None = None) -> int:
    """Serve until SIGINT/SIGTERM; returns the exit code."""
    import zenoh

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(zenoh_config("router", connect or [], listen))
    try:
        log.info("router listening", extra={"listen": listen})
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    log.info("router stopped")
    return 0
