"""A Zenoh router in a Python process: the local default, so no ``zenohd`` build is needed.

A zenoh-python session opened in ``router`` mode relays between client sessions (no plugins, no
storage), which is all the LTODO services need on one machine. Docker deployments may use the same
command or a ``zenohd`` built with ``cargo install zenohd --locked``.
"""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path

from services.runtime.bus import zenoh_config

log = logging.getLogger(__name__)


def router_config(listen: list[str], connect: list[str] | None = None, users: Path | None = None):
    """The router's Zenoh config; with ``users`` (a ``user:password`` file) it admits only those
    users and applies the project's access control (:mod:`services.access`)."""
    import json

    conf = zenoh_config("router", connect or [], listen, env={})
    if users is not None:
        from services.access import access_control, read_users

        names = read_users(users)
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(users).resolve())))
        conf.insert_json5("access_control", json.dumps(access_control(names)))
    return conf


def run_router(listen: list[str], connect: list[str] | None = None, users: Path | None = None) -> int:
    """Serve until SIGINT/SIGTERM; returns the exit code."""
    import zenoh

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(router_config(listen, connect, users))
    try:
        log.info("router listening", extra={"listen": listen, "authenticated": users is not None})
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    log.info("router stopped")
    return 0
