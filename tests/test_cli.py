"""The ``ltodo`` command as a newcomer meets it: ``--help`` names every command, and commands
compose through pipes (``ltodo trace IMG --json | ltodo topology -``)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from ltodo import image_io
from ltodo.perception.synth import SynthParams, render
from services import cli
from services.topology.cli import report_state, state_from_traces
from tests.conftest import REPO

HANG = 600.0  # seconds: bounds a hang only


def _commands(parser) -> dict[str, str]:
    """Every subcommand the parser dispatches, with its help line."""
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return {a.dest: a.help for a in sub._choices_actions}


def test_help_lists_every_command_on_one_line_each():
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG,
    )
    assert out.returncode == 0, out.stderr
    listing = out.stdout.split("commands:", 1)[1]
    lines = {m.group(1): m.group(2) for m in re.finditer(r"^    (\S+)\s+(\S.*)$", listing, re.M)}
    commands = _commands(cli.build_parser())
    assert {"trace", "topology", "data", "train", "sim", "episode", "bench"} <= set(commands)
    assert set(lines) == set(commands)  # every command listed, each on its own line with its help
    for name, text in commands.items():
        assert text and lines[name] == text, name  # a help line, not wrapped onto a second line


@pytest.mark.parametrize("name", sorted(cli.DELEGATED))
def test_every_delegated_command_answers_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: ltodo" in capsys.readouterr().out


@pytest.fixture(scope="module")
def looped_image(tmp_path_factory):
    """A procedural one-cable image with a loop (the cable crosses itself), and its first pixel."""
    params = SynthParams(
        width=516,
        height=386,
        cables=(1, 1),
        loops=(1, 1),
        distractors=(0, 0),
        p_plug=0.0,
        p_tangle=0.0,
        length=(1000.0, 1200.0),
        cable_width=(14.0, 18.0),
    )
    scene = render(3, params)
    path = tmp_path_factory.mktemp("pipe") / "scene.png"
    image_io.write(path, scene.rgb)
    return path, scene.cables[0].pixels[0]


def test_trace_json_pipes_into_topology(looped_image):
    image, (x, y) = looped_image
    ltodo = [sys.executable, "-m", "services.cli"]
    trace = subprocess.run(
        [
            *ltodo,
            "trace",
            str(image),
            "--start",
            f"{x},{y}",
            "--json",
        ],  # the learned tracer: it passes crossings
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG,
    )
    assert trace.returncode == 0, trace.stderr
    topo = subprocess.run(
        [*ltodo, "topology", "-", "--json"],
        input=trace.stdout,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=HANG,
    )
    assert topo.returncode == 0, topo.stderr
    piped = json.loads(topo.stdout)
    # the same analysis as in-process on the same traces: the pipe loses nothing on the way
    assert piped == json.loads(json.dumps(report_state(state_from_traces(json.loads(trace.stdout)))))
    assert piped["crossings"], "the looped cable crosses itself"
    assert piped["knotted"] in (True, False)


def test_topology_reads_a_crossing_file_from_stdin(monkeypatch, capsys):
    import io

    from tests.topology.state_cases import trefoil

    monkeypatch.setattr(sys, "stdin", io.StringIO(json.dumps({"polyline": trefoil(150).tolist()})))
    assert cli.main(["topology", "-", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["knot_type"] == "3_1"


def test_topology_traces_without_an_image_fail_clearly(monkeypatch, capsys):
    import io

    doc = {"traces": [{"points": [[0, 0], [10, 0], [10, 10]]}]}
    monkeypatch.setattr(sys, "stdin", io.StringIO(json.dumps(doc)))
    assert cli.main(["topology", "-"]) == 2
    assert "without an image" in capsys.readouterr().err


def _experiment_args(*argv: str):
    return cli.build_parser().parse_args(["experiment", *argv])


@pytest.mark.parametrize(
    ("argv", "error"),
    [
        (["untangle", "--tier", "A1"], "unknown tier 'A1'; tiers: D1, D2, D3"),
        (["inspect", "--tier", "D1"], "unknown tier 'D1'; tiers: A1, A2, A3"),
        (["untangle", "--tier", "D1", "--trials", "0"], "--trials and --max-actions must be >= 1"),
        (["inspect", "--tier", "A1", "--max-actions", "0"], "--trials and --max-actions must be >= 1"),
        (["untangle"], "--tier is required; tiers: D1, D2, D3"),
    ],
)
def test_experiment_arguments_are_checked_before_any_stack_starts(argv, error, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_with_stack", lambda *a: pytest.fail("a stack was started"))
    assert cli.main(["experiment", *argv]) == 2
    assert capsys.readouterr().err == f"ltodo experiment: {error}\n"


def test_experiment_without_a_kind_lists_every_experiment_with_its_command(monkeypatch, capsys):
    monkeypatch.setattr(cli, "_with_stack", lambda *a: pytest.fail("a stack was started"))
    assert cli.main(["experiment"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["EXPERIMENT", "PAPER", "COMMAND", "WRITES"]
    tables = [line.split("Table ")[1].split()[0] for line in lines[1:]]
    assert tables == ["6", "7", "8", "9", "10"]
    for line in lines[1:]:
        command = line.split("  ")
        assert any(c.strip().startswith(("ltodo ", "not built")) for c in command), line
    # each listed command is one this CLI runs
    for _name, _table, command, _out in cli.EXPERIMENTS:
        words = command.split()
        if words[0] == "ltodo":
            known = cli.BENCHMARKS if words[1] == "bench" else {"untangle", "inspect"}
            assert words[1] in ("bench", "experiment") and words[2] in known, command


@pytest.mark.parametrize(("kind", "tier", "default"), [("untangle", "D2", 12), ("inspect", "A3", 2)])
def test_each_experiment_kind_has_its_own_action_budget(kind, tier, default):
    from ltodo.experiments import inspection, untangling

    tiers = untangling.TIERS if kind == "untangle" else inspection.TIERS
    args = _experiment_args(kind, "--tier", tier)
    assert cli._experiment_args_ok(args, tiers, default) and args.max_actions == default
    args = _experiment_args(kind, "--tier", tier, "--max-actions", "5")
    assert cli._experiment_args_ok(args, tiers, default) and args.max_actions == 5


def test_an_experiment_prints_its_table_and_writes_unless_told_not_to(monkeypatch, capsys, tmp_path):
    import services.experiment as E

    monkeypatch.setattr(E, "code_version", lambda: "c0de")
    monkeypatch.setattr(cli, "_with_stack", lambda args, name, body: body("the bus"))
    asked, written = [], []

    def run(bus, jsonl):
        asked.append((bus, jsonl))
        return "summary", ["result"]

    def write(summary, results, code):
        written.append((summary, results, code))

    args = _experiment_args("untangle", "--tier", "D1", "--jsonl", str(tmp_path / "r.jsonl"))
    assert cli._run_experiment(args, run, lambda s: f"table of {s}", write) == 0
    assert asked == [("the bus", tmp_path / "r.jsonl")] and written == [("summary", ["result"], "c0de")]
    assert capsys.readouterr().out == "table of ['summary']\nwritten to EXPERIMENTS.md\n"

    args = _experiment_args("inspect", "--tier", "A1", "--no-write")
    assert cli._run_experiment(args, run, lambda s: "table", write) == 0
    assert asked[-1] == ("the bus", None) and len(written) == 1
    assert capsys.readouterr().out == "table\n"

    def refused(bus, jsonl):
        raise E.ExperimentError("no such scene")

    assert cli._run_experiment(args, refused, lambda s: "table", write) == 1
    out = capsys.readouterr()
    assert out.out == "" and out.err == "ltodo experiment: no such scene\n"


def test_demo_run_refuses_a_bad_demo_file_before_any_stack_starts(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_with_stack", lambda *a: pytest.fail("no stack for a bad demo file"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "image": {"width": 10, "height": 10}, "start": [1, 1], "steps": []}')
    assert cli.main(["demo", "run", str(bad), "--scenario", "tie_b2", "--seed", "3"]) == 2
    assert "$.steps: a demonstration needs at least one step" in capsys.readouterr().err
    args = cli.build_parser().parse_args(["demo", "record"])
    assert args.moves == cli.OVERHAND_RECIPE and args.scenario == "tie_b1"
