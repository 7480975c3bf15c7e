"""A Zenoh router in a Python process: the local default, so no ``zenohd`` build is needed.

A zenoh-python session opened in ``router`` mode relays between client sessions (no plugins, no
storage), which is all the LTODO services need on one machine. Docker deployments may use the same
command or a ``zenohd`` built with ``cargo install zenohd --locked``.

Several hosts: each runs one router, and each router also connects (``connect``) to the routers of
the other hosts, so the routers form a mesh and every service, a client of its own host's router,
reaches every other. Zenoh routes router to router (link state), so a query from one host finds a
queryable on any other, and liveliness tokens travel the same way. A configured endpoint whose
router is unreachable (not started yet, or its host cut off) is retried by Zenoh for as long as
the router runs, so a host that comes back rejoins by itself, from either side.

Access control across routers (``users``): every router of a mesh must admit the others. A router
with a users file logs in to the routers it connects to as :data:`~services.access.ROUTER_USER`
with that user's password from the same file (so all routers share one users file); a router with
another router password, or with no users file, is not connected (tests/test_mesh.py). Each router
applies the access rules to what its own clients send (ingress), so what reaches it from another
router was already filtered there; the router user is therefore denied nothing
(:func:`~services.access.access_control`), which is also why its password is as sensitive as the
operator's. It must be: Zenoh's login goes one way, from the router that dials to the one that
listens, so only the listener knows the other as the router user and applies rules to it, and with
routers that dial each other which side that is depends on who got through first (measured: a rule
on the router user dropped the policy's commands across routers, or the executor's declaration,
depending on the order the routers started). User and password authentication encrypts nothing
and the dialer does not check whom it reached: on links between hosts use TLS endpoints as well
(README).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
from pathlib import Path
from typing import Any

from services.runtime.bus import zenoh_config

log = logging.getLogger(__name__)


def router_config(listen: list[str], connect: list[str] | None = None, users: Path | None = None) -> Any:
    """The router's Zenoh config: listening on ``listen``, connected to the other routers of a
    mesh on ``connect``; with ``users`` (a ``user:password`` file) it admits only those users,
    applies the project's access control (:mod:`services.access`) and, when it connects to other
    routers, logs in to them as the router user of that file (:mod:`services.router`)."""
    connect = list(connect or [])
    conf = zenoh_config("router", connect, listen, env={})
    if users is not None:
        from services.access import ROUTER_USER, AccessError, access_control, read_users

        names = read_users(users)
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(users).resolve())))
        conf.insert_json5("access_control", json.dumps(access_control(names)))
        if connect:
            if ROUTER_USER not in names:
                raise AccessError(
                    f"users file {users}: a router that connects to other routers logs in to them as "
                    f"{ROUTER_USER!r}; add a {ROUTER_USER}:<password> line (the same file on every host)"
                )
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(ROUTER_USER))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(names[ROUTER_USER]))
    return conf


def run_router(listen: list[str], connect: list[str] | None = None, users: Path | None = None) -> int:
    """Serve until SIGINT/SIGTERM; returns the exit code."""
    import zenoh

    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = zenoh.open(router_config(listen, connect, users))
    try:
        log.info(
            "router listening on %s, connecting to %s (authenticated: %s)",
            ", ".join(listen),
            ", ".join(connect or []) or "no other router",
            users is not None,
        )
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    log.info("router stopped")
    return 0
