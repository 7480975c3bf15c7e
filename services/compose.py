"""Driving the docker compose deployment (compose.yaml) from Python: for the compose tests and
``ltodo bench scaling --compose``.

A thin wrapper over the ``docker-compose`` (or ``docker compose``) command line rather than a
Docker API client: the command line is what users run, so the tests exercise the same path, and
it needs no further dependency. Each :class:`Compose` is one compose *project* (its own
containers, network and published port), so tests can run beside a user's own deployment.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
IMAGES = ("ltodo-python:dev", "ltodo-executor:dev")


class ComposeError(RuntimeError):
    """A compose command failed; the message holds its output's tail."""


def compose_command() -> list[str] | None:
    """``docker-compose`` (v1, Debian's package) or ``docker compose`` (the v2 plugin), or None."""
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker"):
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True, check=False)
        if probe.returncode == 0:
            return ["docker", "compose"]
    return None


def docker_ready() -> str | None:
    """None when a Docker engine answers and the images are built, else why not (a skip reason)."""
    if compose_command() is None:
        return "no docker-compose"
    if subprocess.run(["docker", "info"], capture_output=True, check=False).returncode != 0:
        return "the Docker daemon does not answer"
    for image in IMAGES:
        if subprocess.run(["docker", "image", "inspect", image], capture_output=True, check=False).returncode:
            return f"image {image} not built (bash scripts/build-images.sh)"
    return None


@dataclass
class Compose:
    """One compose project of compose.yaml, with its own name, port and environment."""

    project: str
    env: dict[str, str] = field(default_factory=dict)
    file: Path = REPO / "compose.yaml"

    def run(self, *args: str, timeout: float = 600.0, check: bool = True) -> subprocess.CompletedProcess:
        cmd = compose_command()
        if cmd is None:
            raise ComposeError("docker-compose is not installed")
        proc = subprocess.run(
            [*cmd, "-p", self.project, "-f", str(self.file), *args],
            env={**os.environ, **self.env},
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        if check and proc.returncode != 0:
            tail = (proc.stdout + proc.stderr)[-3000:]
            raise ComposeError(f"docker-compose {' '.join(args)} exited {proc.returncode}:\n{tail}")
        return proc

    def up(self, services: Sequence[str] = (), scale: Mapping[str, int] | None = None) -> None:
        """Start ``services`` (default: all long-running ones) detached, waiting for nothing."""
        args = ["up", "-d", "--no-build"]
        for name, count in (scale or {}).items():
            args += ["--scale", f"{name}={count}"]
        self.run(*args, *services)

    def down(self) -> None:
        self.run("down", "--remove-orphans", "-t", "20", check=False, timeout=300)

    def containers(self, service: str) -> list[str]:
        """Full ids of the service's containers, running or not, in replica order."""
        out = self.run("ps", "-q", service).stdout.split()
        return sorted(out, key=lambda c: self.inspect(c, "{{.Name}}"))

    def inspect(self, container: str, fmt: str) -> str:
        proc = subprocess.run(
            ["docker", "inspect", "-f", fmt, container], capture_output=True, text=True, check=False
        )
        if proc.returncode:
            raise ComposeError(f"docker inspect {container}: {proc.stderr.strip()}")
        return proc.stdout.strip()

    def health(self, container: str) -> str:
        """healthy, unhealthy, starting, or none (no healthcheck)."""
        return self.inspect(container, "{{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}")

    def wait_healthy(self, services: Sequence[str], timeout: float) -> None:
        """Until every container of ``services`` reports healthy, or ComposeError naming those
        that do not."""
        deadline = time.monotonic() + timeout
        while True:
            states = {c[:12]: self.health(c) for s in services for c in self.containers(s)}
            if states and all(v == "healthy" for v in states.values()):
                return
            if time.monotonic() >= deadline:
                raise ComposeError(f"not healthy after {timeout:.0f} s: {states}\n{self.logs()[-3000:]}")
            time.sleep(2.0)

    def logs(self, *services: str) -> str:
        proc = self.run("logs", "--no-color", *services, check=False, timeout=120)
        return proc.stdout + proc.stderr

    def kill(self, container: str, sig: str = "KILL") -> None:
        subprocess.run(["docker", "kill", "-s", sig, container], capture_output=True, check=True)

    def cpu_seconds(self, container: str) -> float:
        """CPU seconds the container's processes have used (its cgroup's accounting), the work a
        replica did whoever asked it."""
        cid = self.inspect(container, "{{.Id}}")
        for path in (
            Path(f"/sys/fs/cgroup/cpuacct/docker/{cid}/cpuacct.usage"),  # cgroup v1, cgroupfs
            Path(f"/sys/fs/cgroup/cpu,cpuacct/docker/{cid}/cpuacct.usage"),
        ):
            if path.exists():
                return int(path.read_text()) / 1e9
        for path in (
            Path(f"/sys/fs/cgroup/system.slice/docker-{cid}.scope/cpu.stat"),  # cgroup v2, systemd
            Path(f"/sys/fs/cgroup/docker/{cid}/cpu.stat"),
        ):
            if path.exists():
                usage = dict(line.split() for line in path.read_text().splitlines())
                return int(usage["usage_usec"]) / 1e6
        raise ComposeError(f"no cgroup CPU accounting found for container {cid[:12]}")
