"""Only the policy and the operator may command the executor (services/access.py, Zenoh's user
and password authentication and access control at the router)."""

from __future__ import annotations

import json
import threading
import time

import pytest

from ltodo_msgs import motion_pb2
from services import launcher
from services.access import AccessError, access_control, read_users, write_users
from services.runtime.bus import NoReply, ZenohBus, zenoh_config

HOME = motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))


def test_users_file_round_trip_is_private_and_bad_files_say_where(tmp_path):
    users = write_users(tmp_path / "users.txt", ["executor", "policy", "recorder"])
    assert read_users(tmp_path / "users.txt") == users and len(set(users.values())) == 3
    assert (tmp_path / "users.txt").stat().st_mode & 0o077 == 0, "readable by its owner only"
    (tmp_path / "bad.txt").write_text("policy:x\nrecorder\n")
    with pytest.raises(AccessError, match="line 2: expected user:password"):
        read_users(tmp_path / "bad.txt")
    with pytest.raises(AccessError, match="No such file"):
        read_users(tmp_path / "missing.txt")


def test_the_rules_deny_commands_and_motion_to_everybody_else():
    acl = access_control(["executor", "policy", "operator", "recorder", "perception"])
    by_rule = {p["rules"][0]: p["subjects"][0] for p in acl["policies"]}
    users = {s["id"]: s["usernames"] for s in acl["subjects"]}
    assert users[by_rule["command-query"]] == ["executor", "perception", "recorder"]
    assert users[by_rule["motion-put"]] == ["operator", "perception", "policy", "recorder"]
    assert acl["default_permission"] == "allow" and all(r["permission"] == "deny" for r in acl["rules"])


def test_routers_of_a_mesh_log_in_to_each_other_as_the_router_user_which_the_rules_leave_alone(tmp_path):
    from services.cli import build_parser
    from services.router import router_config

    acl = access_control(["router", "executor", "policy", "recorder"])
    assert all("router" not in s["usernames"] for s in acl["subjects"]), "it relays, others filter"
    users = tmp_path / "users.txt"
    passwords = write_users(users, ["router", "executor", "policy"])
    conf = router_config(["tcp/0.0.0.0:7447"], ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"], users)
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "router"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == passwords["router"]
    alone = router_config(["tcp/127.0.0.1:7447"], [], users)  # one host: it logs in nowhere
    assert json.loads(alone.get_json("transport/auth/usrpwd/user")) in ("", None)
    write_users(tmp_path / "no-router.txt", ["executor", "policy"])
    with pytest.raises(AccessError, match="add a router:<password> line"):
        router_config(["tcp/0.0.0.0:7447"], ["tcp/10.0.0.2:7447"], tmp_path / "no-router.txt")
    args = build_parser().parse_args(
        ["router", "--connect", "tcp/10.0.0.2:7447", "--connect", "tcp/10.0.0.3:7447"]
    )
    assert args.connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]


def test_credentials_come_in_pairs():
    with pytest.raises(ValueError, match="both"):
        zenoh_config("client", [], [], env={"LTODO_ZENOH_USER": "policy"})


@pytest.mark.slow
def test_in_a_secure_stack_only_the_policy_commands_the_executor_and_nothing_else_moves(
    tmp_path, executor_bin
):
    stack = launcher.Stack(run_dir=tmp_path, port=launcher.free_port(), services=("topology",), secure=True)
    stack.start(timeout=120.0)
    opened: list[ZenohBus] = []

    def client(user: str) -> ZenohBus:
        bus = ZenohBus.open("client", [stack.endpoint], [], env=stack.credentials(user))
        opened.append(bus)
        return bus

    try:
        watcher = client("simulator")  # what a simulator or robot driver would take
        moved: list[motion_pb2.JointSetpoint] = []
        got = threading.Event()
        watcher.subscribe(
            "ltodo/executor/setpoint", motion_pb2.JointSetpoint, lambda m, _k: (moved.append(m), got.set())
        )
        # a process with valid credentials that is not a commander: its command never arrives
        rogue = client("recorder")
        with pytest.raises(NoReply):
            rogue.query("ltodo/executor/command", HOME, motion_pb2.CommandAck, timeout=3.0)
        # nor do setpoints it publishes itself
        rogue.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint).put(
            motion_pb2.JointSetpoint(command_id=666, index=0, last=True)
        )
        time.sleep(1.0)
        assert moved == [], "nothing moved on the rogue's command or setpoint"
        # the policy's command is accepted, and the executor streams
        (ack,) = client("policy").query("ltodo/executor/command", HOME, motion_pb2.CommandAck, timeout=10.0)
        assert ack.accepted, ack
        assert got.wait(10), "the policy's command moved the robot"
        assert all(m.command_id != 666 for m in moved)
        # `ltodo status` from another terminal: a Stack of the same run dir finds the operator's login
        assert launcher.operator_env(tmp_path)["LTODO_ZENOH_USER"] == "operator"
        seen = {st.instance for st in launcher.Stack(run_dir=tmp_path, port=stack.port).statuses()}
        assert {"executor-1", "topology-1"} <= seen
        # no credentials, or wrong ones: not even admitted
        for env in ({}, {"LTODO_ZENOH_USER": "policy", "LTODO_ZENOH_PASSWORD": "guess"}):
            with pytest.raises(Exception, match="connect"):
                opened.append(ZenohBus.open("client", [stack.endpoint], [], env=env))
    finally:
        for bus in opened:
            bus.close()
        stack.stop()
