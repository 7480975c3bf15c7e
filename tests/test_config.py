"""Config layering: defaults < file < LTODO_* environment < CLI, with typed conversion."""

from __future__ import annotations

import dataclasses
import json

import pytest

from services.runtime.config import ConfigError, RuntimeConfig, load_config, setting


@dataclasses.dataclass
class DemoConfig(RuntimeConfig):
    period: float = setting(0.004, "control period, seconds")
    steps: int = setting(10, "steps")
    dry_run: bool = setting(False, "do nothing")


def test_defaults_when_nothing_is_given():
    cfg = load_config(DemoConfig, [], env={})
    assert cfg.period == 0.004 and cfg.steps == 10 and cfg.dry_run is False
    assert cfg.connect == ["tcp/127.0.0.1:7447"] and cfg.mode == "client"


def test_each_layer_overrides_the_one_before(tmp_path):
    path = tmp_path / "svc.toml"
    path.write_text('period = 0.01\nsteps = 20\nconnect = ["tcp/10.0.0.1:7447"]\nlog_level = "debug"\n')
    env = {"LTODO_CONFIG": str(path), "LTODO_STEPS": "30", "LTODO_DRY_RUN": "yes"}
    cfg = load_config(DemoConfig, ["--dry-run", "false"], env=env)
    assert cfg.period == 0.01  # file over default
    assert cfg.connect == ["tcp/10.0.0.1:7447"]
    assert cfg.log_level == "debug"
    assert cfg.steps == 30  # env over file
    assert cfg.dry_run is False  # CLI over env


def test_cli_config_flag_and_json_file(tmp_path):
    path = tmp_path / "svc.json"
    path.write_text(json.dumps({"steps": 5}))
    cfg = load_config(DemoConfig, ["--config", str(path), "--connect", "tcp/a:1, tcp/b:2"], env={})
    assert cfg.steps == 5
    assert cfg.connect == ["tcp/a:1", "tcp/b:2"]


def test_env_of_other_services_is_ignored():
    cfg = load_config(DemoConfig, [], env={"LTODO_OUT_DIR": "x", "LTODO_STEPS": "3"})
    assert cfg.steps == 3


@pytest.mark.parametrize(
    ("argv", "env", "file_text", "needle"),
    [
        (["--steps", "abc"], {}, None, "--steps"),
        ([], {"LTODO_PERIOD": "fast"}, None, "LTODO_PERIOD"),
        ([], {"LTODO_DRY_RUN": "maybe"}, None, "not a boolean"),
        ([], {}, "stpes = 3\n", "unknown setting 'stpes'"),
        ([], {}, "steps = 2.5\n", "not an integer"),
        ([], {}, "steps = [\n", "config file"),
    ],
)
def test_bad_values_name_the_layer_and_field(tmp_path, argv, env, file_text, needle):
    if file_text is not None:
        path = tmp_path / "bad.toml"
        path.write_text(file_text)
        env = {**env, "LTODO_CONFIG": str(path)}
    with pytest.raises(ConfigError, match=needle):
        load_config(DemoConfig, argv, env=env)


def test_missing_config_file_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="No such file"):
        load_config(DemoConfig, ["--config", str(tmp_path / "nope.toml")], env={})
