"""`swarm router` as a real subprocess: agents in client mode join through it and it prints
their joins, leaves and a table; SIGTERM closes it with status 0; bad arguments are clear
errors with status 2."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm_service.bus import AgentBus, BusConfig, Mode, Role, State, parse_endpoint

SWARM = [sys.executable, "-m", "swarm_service.cli"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _lines(path: Path) -> list[dict]:
    out = []
    for ln in path.read_text().splitlines():
        with contextlib.suppress(ValueError):  # a partly written last line
            out.append(json.loads(ln))
    return out


def _wait(path: Path, pred, timeout_s: float = 15.0) -> list[dict]:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        lines = _lines(path)
        if pred(lines):
            return lines
        time.sleep(0.05)
    raise AssertionError(path.read_text())


@pytest.mark.slow
def test_router_relays_between_clients_prints_joins_leaves_and_stops_on_sigterm(
    tmp_path: Path,
) -> None:
    port = _free_port()
    log = tmp_path / "router.log"
    with open(log, "wb") as f:
        p = subprocess.Popen([*SWARM, "router", "--listen", f"tcp/127.0.0.1:{port}",
                              "--lease-s", "1", "--json", "--table-s", "0.5"],
                             stdout=f, stderr=subprocess.STDOUT, env=ENV)  # fmt: skip
    try:
        _wait(log, lambda ls: any(e["event"] == "start" for e in ls))
        cfg = BusConfig(mode=Mode.CLIENT, connect=(parse_endpoint(f"tcp/127.0.0.1:{port}"),))
        members = ["lead", "f1"]
        with (
            AgentBus(cfg, swarm="alpha", agent_id="f1", members=members) as f1,
            AgentBus(cfg, swarm="alpha", agent_id="lead", members=members) as lead,
        ):
            # data goes client -> router -> client
            deadline = time.monotonic() + 10.0
            while f1.latest("lead") is None and time.monotonic() < deadline:
                lead.publish_state(State(Role.LEADER, (1.0, 0.0), 0, 1.0, 0.0))
                f1.wait_for(lambda: f1.latest("lead") is not None, 0.05)
            assert f1.latest("lead") is not None
            assert f1.wait_for(lambda: "lead" in f1.alive(), 5.0)
            _wait(log, lambda ls: {e.get("agent") for e in ls if e["event"] == "join"}
                  >= {"f1", "lead"})  # fmt: skip
            _wait(log, lambda ls: any(e["event"] == "alive" and e["agents"] == ["alpha/f1",
                                      "alpha/lead"] for e in ls))  # fmt: skip
        _wait(log, lambda ls: {e.get("agent") for e in ls if e["event"] == "leave"}
              >= {"f1", "lead"})  # fmt: skip
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
        assert _lines(log)[-1]["event"] == "stop"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--listen", "tcp/127.0.0.1"], "expected <host>:<port>"),
        (["--listen", "tcp/127.0.0.1:0"], "fixed port"),
        (["--config", "/nonexistent.json5"], "does not exist"),
        (["--lease-s", "0"], "--lease-s"),
        (["--swarm", "bad name"], "--swarm"),
    ],
)
def test_bad_router_arguments_are_clear_errors(args: list[str], message: str) -> None:
    r = subprocess.run([*SWARM, "router", *args], capture_output=True, text=True, timeout=30,
                       env=ENV)  # fmt: skip
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_print_acl_into_a_closed_pipe_is_quiet(tmp_path: Path) -> None:
    """`swarm router --print-acl swarm.toml | head`: the reader may go before the writer."""
    from swarm_service.ops.demo import demo_config

    cfg = tmp_path / "swarm.toml"
    cfg.write_text(demo_config(3, 25000, [31001, 31002, 31003], tmp_path / "state", "rls",
                               0.05))
    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody reads: the first write gets EPIPE
    try:
        r = subprocess.run([*SWARM, "router", "--print-acl", str(cfg)], stdout=write_end,
                           stderr=subprocess.PIPE, text=True, timeout=30, env=ENV)
    finally:
        os.close(write_end)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    ok = subprocess.run([*SWARM, "router", "--print-acl", str(cfg)], capture_output=True,
                        text=True, timeout=30, env=ENV)
    assert ok.returncode == 0 and "access_control" in json.loads(ok.stdout)


def test_print_acl_json5_regenerates_the_shipped_mtls_block_and_auto_follows_the_config() -> None:
    from argparse import Namespace

    from swarm_service.ops.router import acl_subjects

    deploy = Path(__file__).resolve().parents[2] / "deploy"
    r = subprocess.run([*SWARM, "router", "--print-acl", str(deploy / "swarm.toml"),
                        "--acl-subjects", "cert", "--json5"], capture_output=True, text=True,
                       timeout=30, env=ENV)
    assert r.returncode == 0, r.stderr
    assert 'cert_common_names: ["f1"]' in r.stdout
    assert r.stdout in (deploy / "zenoh" / "router-mtls.json5").read_text()
    z = Namespace(user_password_file=None, tls_mtls=True)
    assert acl_subjects("auto", z) == (False, True)
    assert acl_subjects("auto", Namespace(user_password_file="p", tls_mtls=False)) == (True, False)
    assert acl_subjects("auto", Namespace(user_password_file="p", tls_mtls=True)) == (True, True)
    assert acl_subjects("auto", Namespace(user_password_file=None, tls_mtls=False)) == (True, False)
    assert acl_subjects("both", z) == (True, True)
