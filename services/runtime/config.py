"""Typed service configuration, layered one way: defaults, then file, then ``LTODO_*``, then CLI.

A service declares a dataclass that extends :class:`RuntimeConfig`; every field has a type, a
default and a ``help`` (with its unit) in its metadata. :func:`load_config` fills it from the four
layers, converting strings by the field's type and rejecting unknown keys, so a typo in a file or
a variable fails loudly instead of being ignored.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tomllib
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

ENV_PREFIX = "LTODO_"

C = TypeVar("C", bound="RuntimeConfig")


class ConfigError(ValueError):
    """A configuration value could not be read; the message names the layer and the field."""


def _field(default: Any, help: str, **kw: Any) -> Any:
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata={"help": help}, **kw)
    return dataclasses.field(default=default, metadata={"help": help}, **kw)


setting = _field
"""Declare a config field: ``period: float = setting(0.004, "control period, seconds")``."""


@dataclasses.dataclass
class RuntimeConfig:
    """Settings every service shares: how to reach the bus and how to log."""

    connect: list[str] = setting(
        ["tcp/127.0.0.1:7447"], "Zenoh endpoints to connect to (comma-separated in env/CLI)"
    )
    listen: list[str] = setting([], "Zenoh endpoints to listen on (empty: none)")
    mode: str = setting("client", "Zenoh mode: client (of a router, the default), peer or router")
    instance: str = setting("", "unique instance name (default: <service>-<host>-<pid>)")
    registry: str = setting("", "path of the key registry (default: proto/registry.json)")
    tap: bool = setting(
        True,
        "publish every answered query on ltodo/tap/<service>/<instance> for recorders "
        "(after the reply, dropped under congestion), and batched copies of control-rate publications "
        "on ltodo/stream/<service>/<instance> (false: both off)",
    )
    log_level: str = setting("info", "debug, info, warning or error")
    log_format: str = setting("json", "json (one object per line) or text")

    def as_dict(self) -> dict[str, Any]:
        """Plain values, for logging the resolved config at start."""
        return dataclasses.asdict(self)


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _convert(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    try:
        if origin is list:
            (item,) = typing.get_args(hint) or (str,)
            if isinstance(value, str):
                value = [v.strip() for v in value.split(",") if v.strip()]
            if not isinstance(value, list):
                raise TypeError(f"expected a list, got {type(value).__name__}")
            return [_convert(v, item, where) for v in value]
        if hint is bool:
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in {"1", "true", "yes", "on"}:
                return True
            if text in {"0", "false", "no", "off"}:
                return False
            raise ValueError(f"not a boolean: {value!r}")
        if hint is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError(f"not an integer: {value!r}")
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise ValueError(f"not a number: {value!r}")
            return float(value)
        if hint is Path:
            return Path(value)
        if hint is str:
            if not isinstance(value, str):
                raise TypeError(f"expected a string, got {type(value).__name__}")
            return value
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    raise ConfigError(f"{where}: unsupported field type {hint!r}")


def _read_file(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"config file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: top level must be a table/object")
    return data


def load_config(
    cls: type[C],
    argv: Sequence[str] | None = None,
    env: Mapping[str, str] | None = None,
    prog: str | None = None,
) -> C:
    """Build ``cls`` from defaults, ``--config FILE`` (or ``LTODO_CONFIG``), ``LTODO_*``, then CLI.

    ``argv`` defaults to no arguments (not ``sys.argv``) so that tests are hermetic; service entry
    points pass ``sys.argv[1:]``.
    """
    env = os.environ if env is None else env
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    parser = argparse.ArgumentParser(prog=prog, description=cls.__doc__)
    parser.add_argument("--config", help="TOML or JSON file of settings (or LTODO_CONFIG)")
    for name, f in fields.items():
        parser.add_argument(
            "--" + name.replace("_", "-"), dest=name, default=None, help=f.metadata.get("help")
        )
    args = parser.parse_args(list(argv or []))

    values: dict[str, Any] = {}
    config_path = args.config or env.get(ENV_PREFIX + "CONFIG")
    if config_path:
        for key, raw in _read_file(Path(config_path)).items():
            if key not in fields:
                raise ConfigError(f"config file {config_path}: unknown setting {key!r}")
            values[key] = _convert(raw, hints[key], f"config file {config_path}: {key}")
    # Only this config's own LTODO_* names are read: other variables may belong to other services.
    for name in fields:
        var = ENV_PREFIX + name.upper()
        if var in env:
            values[name] = _convert(env[var], hints[name], f"environment {var}")
    for name in fields:
        raw = getattr(args, name)
        if raw is not None:
            values[name] = _convert(raw, hints[name], f"--{name.replace('_', '-')}")
    return cls(**values)
