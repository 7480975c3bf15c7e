"""Who may move the robot: user/password authentication and Zenoh access control at the router.

Without it, any process that reaches the router could send the executor a motion command, or
publish setpoints the simulator (or a robot driver) takes directly, bypassing every check of the
executor. A router started with ``ltodo router --users FILE`` therefore

- admits only sessions that log in with a user and password of ``FILE`` (one ``user:password``
  a line, Zenoh's own dictionary format; ``LTODO_ZENOH_USER`` / ``LTODO_ZENOH_PASSWORD`` on the
  client side, services and executor alike), and
- drops, with Zenoh's access control, what only some users may do (:func:`access_control`):
  a query on ``ltodo/executor/command`` from anybody but the :data:`COMMANDERS` (the policy and
  an operator's tool), a queryable declared on it by anybody but the executor, and setpoints or
  gripper commands published by anybody but the executor. A dropped command gets no reply (the
  querier sees "no reply"), and nothing moves.

Everything else stays allowed (status, recording, perception ...). On several hosts, each
host's router logs in to the others as :data:`ROUTER_USER`, which the rules leave alone: each
router already filtered what its own clients sent (:mod:`services.router`). ``ltodo up --secure``
writes a users file with a random password per process into its run directory (mode 0600) and
starts everything with its own credentials; the ``operator`` user is for tools such as ``ltodo episode``.
For links that leave the machine, add TLS as the README describes (Zenoh's ``tls/`` endpoints with
a certificate per host); access control then can also match certificate names.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterable
from pathlib import Path

#: users that may command the executor
COMMANDERS = ("policy", "operator")
#: the only user that may serve commands and publish what moves the robot
EXECUTOR_USER = "executor"
#: the user a router logs in as to the other routers of a mesh (services.router): it relays what
#: the other routers already filtered at their own clients' ingress, so it is denied nothing
ROUTER_USER = "router"
COMMAND_KEY = "ltodo/executor/command"
MOTION_KEYS = ("ltodo/executor/setpoint", "ltodo/executor/gripper")


class AccessError(ValueError):
    """A users file that cannot be used."""


def read_users(path: Path) -> dict[str, str]:
    """``user -> password`` from a dictionary file (``user:password`` lines; blank lines and
    ``#`` comments skipped)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise AccessError(f"users file {path}: {exc.strerror}") from None
    users: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise AccessError(f"users file {path}, line {n}: expected user:password")
        if user in users:
            raise AccessError(f"users file {path}, line {n}: {user} appears twice")
        users[user] = password
    if not users:
        raise AccessError(f"users file {path}: no users")
    return users


def write_users(path: Path, names: Iterable[str]) -> dict[str, str]:
    """A users file with a fresh random password for each name, readable by its owner only."""
    users = {name: secrets.token_urlsafe(18) for name in names}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.writelines(f"{u}:{p}\n" for u, p in users.items())
    return users


def access_control(users: Iterable[str]) -> dict:
    """Zenoh ``access_control`` settings for the router (see the module's docstring)."""
    users = sorted(set(users))
    others_command = [u for u in users if u not in (*COMMANDERS, ROUTER_USER)]
    others_motion = [u for u in users if u not in (EXECUTOR_USER, ROUTER_USER)]
    rules, subjects, policies = [], [], []

    def deny(rule_id: str, messages: list[str], keys: Iterable[str], who: list[str]) -> None:
        if not who:  # nobody to deny (a subject may not be an empty list)
            return
        rules.append(
            {
                "id": rule_id,
                "messages": messages,
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": list(keys),
            }
        )
        subjects.append({"id": f"{rule_id}-users", "usernames": who})
        policies.append({"rules": [rule_id], "subjects": [f"{rule_id}-users"]})

    deny("command-query", ["query"], [COMMAND_KEY], others_command)
    deny("command-serve", ["declare_queryable"], [COMMAND_KEY], others_motion)
    deny("motion-put", ["put"], MOTION_KEYS, others_motion)
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
