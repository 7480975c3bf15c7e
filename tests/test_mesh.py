"""The stack over several hosts: one router per host, the routers in a mesh (``ltodo router
--connect``), every service a client of its own host's router.

The hosts are the project's own: Linux network namespaces ``a``, ``b`` and ``c`` on 10.77.0.0/24,
each with a veth pair into a bridge that lives in a fourth namespace (the switch), so nothing of
the machine's own network is touched. Pulling a host's cable is setting its switch port down.
Needs root and a kernel that lets it make namespaces; otherwise the tests skip and say why.

Measured here (2 cores, busy): a cut-off host's router is given up by the others at the end of
Zenoh's lease (10 s), its replicas' liveliness tokens go with it; after its port comes back up,
the routers' own retries find each other again within about 5 s. At the lease's end the surviving
routers stalled all forwarding for about 9 s in 4 of 5 trials, between a and c too (Zenoh issue
2718); the trace requests' 20 s timeout outlasts that, so they wait instead of failing.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO

PYTHON = sys.executable
ROUTER_PORT = 7447
LOCAL_ROUTER = f"tcp/127.0.0.1:{ROUTER_PORT}"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def _netns_unavailable() -> str | None:
    """Why this machine cannot run the mesh tests, or None when it can."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "needs root to make network namespaces (ip netns add)"
    if shutil.which("ip") is None:
        return "needs iproute2's ip command"
    probe = f"ltodo-probe-{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add is not permitted here: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Proc:
    """A process inside one host's namespace: stdout read line by line (JSON) into a queue by a
    thread of its own, so the process never blocks on a full pipe; stderr in a file for failures."""

    def __init__(self, name: str, popen: subprocess.Popen, log: Any) -> None:
        self.name, self.popen, self.log = name, popen, log
        self.lines: queue.Queue[dict] = queue.Queue()
        self.seen: list[dict] = []
        if popen.stdout is not None:
            threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with contextlib.suppress(json.JSONDecodeError):
                self.lines.put(json.loads(line))

    def next(self, timeout: float) -> dict:
        """The next JSON line; fails with the process's stderr when none comes in ``timeout``."""
        try:
            msg = self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"{self.name}: no output in {timeout} s\n{self.stderr()}") from None
        self.seen.append(msg)
        return msg

    def expect(self, event: str, timeout: float) -> dict:
        """Read lines until one of ``event``; earlier lines stay in :attr:`seen`."""
        deadline = time.monotonic() + timeout
        while True:
            msg = self.next(max(0.1, deadline - time.monotonic()))
            if msg.get("event") == event:
                return msg
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.name}: no {event!r} in {timeout} s; last {msg}")

    def tell(self, line: str) -> None:
        assert self.popen.stdin is not None
        self.popen.stdin.write(line + "\n")
        self.popen.stdin.flush()

    def stderr(self, tail: int = 3000) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read().decode(errors="replace")[-tail:]


class Hosts:
    """Network namespaces as hosts on one switch, and the processes started in them.

    Everything it makes it also removes in :meth:`close` (the fixture calls it however the test
    ends): its processes (SIGTERM, then SIGKILL), then anything still running in its namespaces
    (only this object's processes can be there), then the namespaces and with them their links."""

    SUBNET = "10.77.0"

    def __init__(self) -> None:
        self.tag = f"ltodo-mesh-{os.getpid()}-{uuid.uuid4().hex[:4]}"
        self.switch = f"{self.tag}-sw"
        self.namespaces: list[str] = []
        self.address: dict[str, str] = {}
        self.procs: list[Proc] = []

    def make_switch(self) -> None:
        """The switch: a bridge in a namespace of its own."""
        self._netns("add", self.switch)
        self._run(self.switch, "link", "set", "lo", "up")
        self._run(self.switch, "link", "add", "br0", "type", "bridge")
        self._run(self.switch, "link", "set", "br0", "up")

    def _netns(self, *args: str) -> None:
        _ip("netns", *args)
        if args[0] == "add":
            self.namespaces.append(args[1])

    @staticmethod
    def _run(ns: str, *args: str) -> None:
        _ip("-n", ns, *args)

    def ns(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def add(self, host: str, last_octet: int) -> str:
        """A host with address ``10.77.0.<last_octet>`` on the switch (port ``v<host>``)."""
        ns = self.ns(host)
        self._netns("add", ns)
        self._run(ns, "link", "set", "lo", "up")
        self._run(self.switch, "link", "add", f"v{host}", "type", "veth", "peer", "name", "eth0", "netns", ns)
        self._run(self.switch, "link", "set", f"v{host}", "master", "br0", "up")
        self.address[host] = f"{self.SUBNET}.{last_octet}"
        self._run(ns, "addr", "add", f"{self.address[host]}/24", "dev", "eth0")
        self._run(ns, "link", "set", "eth0", "up")
        return self.address[host]

    def cut(self, host: str) -> None:
        """Pull the host's cable: its switch port goes down (no error reaches either side)."""
        self._run(self.switch, "link", "set", f"v{host}", "down")

    def rejoin(self, host: str) -> None:
        self._run(self.switch, "link", "set", f"v{host}", "up")

    def start(self, host: str, name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
        """``argv`` inside the host's namespace (``ip netns exec`` execs it: a new process, never a
        fork of this one, which could not open a Zenoh session), with this checkout on its path."""
        log = tempfile.TemporaryFile()  # noqa: SIM115 (closed in close())
        full_env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
        popen = subprocess.Popen(
            ["ip", "netns", "exec", self.ns(host), *argv],
            cwd=REPO,
            env=full_env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log,
            text=True,
        )
        proc = Proc(f"{name}@{host}", popen, log)
        self.procs.append(proc)
        return proc

    def router(self, host: str, peers: list[str], users: Path | None = None) -> Proc:
        argv = [PYTHON, "-m", "services.cli", "router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}"]
        for peer in peers:
            argv += ["--connect", f"tcp/{self.address[peer]}:{ROUTER_PORT}"]
        if users is not None:
            argv += ["--users", str(users)]
        return self.start(host, "router", argv)

    def wait_listening(self, host: str, port: int = ROUTER_PORT, timeout: float = 60.0) -> None:
        """Until something accepts TCP connections on the host's loopback ``port`` (checked from
        inside the host: the root namespace cannot see it)."""
        probe = (
            "import socket, sys, time\n"
            f"deadline = time.monotonic() + {timeout}\n"
            "while time.monotonic() < deadline:\n"
            "    with socket.socket() as s:\n"
            f"        if s.connect_ex(('127.0.0.1', {port})) == 0:\n"
            "            sys.exit(0)\n"
            "    time.sleep(0.1)\n"
            "sys.exit(1)\n"
        )
        done = subprocess.run(
            ["ip", "netns", "exec", self.ns(host), PYTHON, "-c", probe], timeout=timeout + 30
        )
        assert done.returncode == 0, f"nothing listens on {host}:{port} after {timeout} s"

    def stop(self, proc: Proc, timeout: float = 20.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit code."""
        if proc.popen.poll() is None:
            proc.popen.send_signal(signal.SIGTERM)
            try:
                proc.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait(10)
        return proc.popen.returncode

    def close(self) -> None:
        for proc in reversed(self.procs):  # clients first, routers last
            with contextlib.suppress(Exception):
                self.stop(proc)
            proc.log.close()
        for ns in self.namespaces:
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:  # nothing else can run in a namespace made by this object
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
        for ns in reversed(self.namespaces):
            _ip("netns", "del", ns, check=False)
        self.namespaces.clear()


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    """Three hosts ``a``, ``b``, ``c`` (10.77.0.1-3) on one switch, removed after the test."""
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    net = Hosts()
    try:
        net.make_switch()
        for octet, host in enumerate("abc", 1):
            net.add(host, octet)
        yield net
    finally:
        net.close()
        assert not [ns for ns in _ip("netns", "list").stdout.split() if ns.startswith(net.tag)]


def _full_mesh(net: Hosts, users: Path | None = None) -> dict[str, Proc]:
    """A router on every host, each connecting to the two others (what the README says to do)."""
    routers = {h: net.router(h, [p for p in "abc" if p != h], users) for h in "abc"}
    for h in "abc":  # a client cannot open its session before its router listens
        net.wait_listening(h)
    return routers


def _requests(lines: list[dict]) -> list[dict]:
    return [m for m in lines if m.get("event") == "request"]


@pytest.mark.slow
def test_a_host_cut_off_and_rejoining_loses_no_request(hosts: Hosts):
    """Perception replicas on hosts b and c, the policy's balanced trace requests from host a
    (two in flight). Host b is cut off while requests flow, then comes back: every request is
    answered once, by c alone while b is away, and b serves again after it rejoined, with no
    process restarted (its router and the others reconnect by themselves)."""
    _full_mesh(hosts)
    for h in "bc":
        argv = [
            PYTHON,
            "-m",
            "services.perception",
            "--connect",
            LOCAL_ROUTER,
            "--instance",
            f"perception-{h}",
        ]
        hosts.start(h, "perception", argv)
    load = hosts.start(
        "a",
        "load",
        [
            PYTHON,
            "-m",
            "tests.mesh_client",
            "load",
            "--expect",
            "perception-b,perception-c",
            "--timeout",
            "20",
        ],
    )
    load.expect("ready", timeout=180)

    def served(since: float, until: float = float("inf")) -> dict[str, int]:
        """Requests sent in [since, until) and answered, by replica."""
        out: dict[str, int] = {}
        for r in _requests(load.seen):
            if since <= r["sent"] < until and r["by"]:
                out[r["by"]] = out.get(r["by"], 0) + 1
        return out

    def wait_for(cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"{what} within {timeout} s; requests: {_requests(load.seen)[-6:]}")
            with contextlib.suppress(AssertionError):
                load.next(timeout=1.0)

    both = lambda counts: all(counts.get(f"perception-{h}", 0) >= 2 for h in "bc")  # noqa: E731
    wait_for(lambda: both(served(0)), 180, "both replicas answered twice (their first traces load the model)")
    t_cut = time.time()
    hosts.cut("b")
    # long enough for the lease to expire: requests b held, or was sent meanwhile, go to c
    wait_for(
        lambda: time.time() - t_cut > 15 and served(t_cut + 12).get("perception-c", 0) >= 3,
        90,
        "c served alone",
    )
    t_back = time.time()
    hosts.rejoin("b")
    wait_for(lambda: served(t_back).get("perception-b", 0) >= 2, 90, "b served again after rejoining")
    load.tell("stop")
    end = load.expect("end", timeout=60)
    with contextlib.suppress(AssertionError):  # the taps that were still on their way
        while True:
            load.next(timeout=2.0)

    requests = _requests(load.seen)
    ids = sorted(r["id"] for r in requests)
    assert ids == list(range(len(ids))), "every request sent reported back, once"
    lost = [r for r in requests if r["error"] or not r["by"]]
    assert not lost, f"lost requests: {lost}"
    assert all(r["traces"] > 0 for r in requests)
    # every request answered once: the querier got one reply for each, from one replica
    by_replica = {h: sum(1 for r in requests if r["by"] == f"perception-{h}") for h in "bc"}
    assert by_replica == {h: end["answered"].get(f"perception-{h}", 0) for h in "bc"}
    assert sum(by_replica.values()) == len(requests)
    # b before the cut and after it rejoined, never while cut off (a reply in flight at the cut
    # may land a moment after it)
    assert served(0, t_cut).get("perception-b", 0) >= 2
    during_b = [r for r in requests if r["by"] == "perception-b" and t_cut + 1.0 < r["done"] < t_back]
    assert not during_b, during_b
    assert served(t_back).get("perception-b", 0) >= 2
    # what b held or was sent while away was not answered by it, and went to c
    retried = [r for r in requests if any(outcome == "no reply" for _i, outcome in r["attempts"])]
    assert retried and all(r["by"] == "perception-c" for r in retried), retried
    assert {i for r in retried for i, o in r["attempts"] if o == "no reply"} == {"perception-b"}
    assert end["retried"] == sum(1 for r in retried for _i, outcome in r["attempts"] if outcome == "no reply")
    # the replicas' own word (their taps, heard on host a): c worked on each of its requests once
    taps = [m for m in load.seen if m.get("event") == "tap"]
    c_worked = sorted(t["request"] for t in taps if t["instance"] == "perception-c")
    assert c_worked == sorted(r["id"] for r in requests if r["by"] == "perception-c")
    # b's before the cut: those it answered (a tap leaves just after its reply, so one answered
    # right at the cut may have lost its tap)
    b_answered = {r["id"] for r in requests if r["by"] == "perception-b"}
    b_tapped = {t["request"] for t in taps if t["instance"] == "perception-b" and t["received"] < t_cut}
    assert b_tapped <= b_answered
    assert {r["id"] for r in requests if r["by"] == "perception-b" and r["done"] < t_cut - 1.0} <= b_tapped


def test_a_secure_mesh_admits_its_routers_and_keeps_commands_to_the_policy(hosts: Hosts, tmp_path: Path):
    """Routers with one users file log in to each other as its ``router`` user: the policy on
    host a commands the executor on host c across two routers, another user's command is dropped
    (on host c as on host a), and a router that does not know the router password is kept out
    of the mesh until it does."""
    from services.access import write_users

    users = tmp_path / "users.txt"
    passwords = write_users(users, ["router", "executor", "policy", "recorder"])
    # Zenoh's user/password authenticates the router that dials to the one that listens, not
    # back, so only the listening side knows who the other is and applies its rules to it. c's
    # router starts first, so a and b dial it: c knows them as the router user (and would drop
    # the policy's command from a if the rules denied that user), and after c's restart below
    # c dials them (a would drop the executor's declaration from c).
    routers = {"c": hosts.router("c", ["a", "b"], users)}
    hosts.wait_listening("c")
    routers |= {h: hosts.router(h, [p for p in "abc" if p != h], users) for h in "ab"}
    for h in "ab":
        hosts.wait_listening(h)

    def login(user: str) -> dict[str, str]:
        return {"LTODO_ZENOH_USER": user, "LTODO_ZENOH_PASSWORD": passwords[user]}

    hosts.start("c", "executor", [PYTHON, "-m", "tests.mesh_client", "serve-command"], env=login("executor"))

    def command(host: str, user: str, timeout: float = 3.0) -> dict:
        argv = [PYTHON, "-m", "tests.mesh_client", "query", "--timeout", str(timeout)]
        proc = hosts.start(host, f"query-{user}", argv, env=login(user))
        try:
            return proc.expect("query", timeout=60)
        finally:
            hosts.stop(proc)

    def answered_within(host: str, user: str, seconds: float) -> float | None:
        """Seconds until the command of ``user`` on ``host`` was answered, or None."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            if command(host, user)["answered"]:
                return time.monotonic() - t0
        return None

    assert answered_within("a", "policy", 60) is not None, "the policy on a reaches the executor on c"
    assert command("a", "policy") == {"event": "query", "answered": True, "accepted": True}
    assert not command("a", "recorder")["answered"], "another user's command is dropped across routers"
    assert not command("c", "recorder")["answered"], "and on the executor's own host"

    # host c's router restarted with another router password: c works on its own, but is out
    wrong = tmp_path / "users-wrong.txt"
    wrong.write_text(
        users.read_text().replace(f"router:{passwords['router']}", "router:not-the-mesh-password")
    )
    hosts.stop(routers["c"])
    t0 = time.monotonic()
    routers["c"] = hosts.router("c", ["a", "b"], wrong)
    hosts.wait_listening("c")
    assert answered_within("c", "policy", 60) is not None, "c's own clients are back on its router"
    time.sleep(10)  # more than two of the routers' retry periods (at most 4 s each)
    assert not command("a", "policy")["answered"], "a router with the wrong password is not admitted"
    kept_out = time.monotonic() - t0
    # with the mesh's password it is admitted again, sooner than the wrong one was kept out (so
    # that was no slow reconnection)
    hosts.stop(routers["c"])
    t0 = time.monotonic()
    routers["c"] = hosts.router("c", ["a", "b"], users)
    hosts.wait_listening("c")
    assert answered_within("a", "policy", 60) is not None, "c's router with the right password rejoins"
    rejoined = time.monotonic() - t0
    assert rejoined < kept_out, (rejoined, kept_out)
