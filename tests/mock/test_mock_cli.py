"""The ``sitl-mock`` command as a real subprocess: arguments, ports, signals, persistence."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from sitl_mock.cli import parse_param

pytestmark = pytest.mark.multiproc
mav = mavutil.mavlink


def free_base(instances: int = 1) -> int:
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * instances > 65535:
            continue
        try:
            for i in range(instances):
                with socket.socket() as t:
                    t.bind(("127.0.0.1", base + 10 * i))
            return base
        except OSError:
            continue
    raise RuntimeError("no free port block")


def run_cli(*args: str, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sitl_mock", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize(
    "args",
    [
        ["--instances", "0"],
        ["--instances", "x"],
        ["--base-port", "70000"],
        ["--speedup", "-1"],
        ["--home", "1,2"],
        ["--home", "100,0,0"],
        ["--udp-out", "nocolon"],
        ["--param", "NOPE=1"],
        ["--param", "SIM_LOSS_PCT=nan"],
        ["--sysid-base", "250", "--instances", "10"],
        ["--no-such-flag"],
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(args: list[str]) -> None:
    r = run_cli(*args)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("sitl-mock: error:")


def test_port_in_use_is_a_clear_error_and_nothing_is_left_bound() -> None:
    base = free_base(3)
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", base + 20))
        blocker.listen(1)
        r = run_cli("--instances", "3", "--base-port", str(base))
    assert r.returncode == 1
    assert (
        r.stderr.strip()
        == f"sitl-mock: error: TCP port {base + 20} is not available: Address already in use"
    )
    with socket.socket() as s:  # all or none: the first two ports were released
        s.bind(("127.0.0.1", base))


def test_param_argument_parses_instance_prefix() -> None:
    assert parse_param("1:sim_bias_z=0.25") == (1, "SIM_BIAS_Z", 0.25)
    assert parse_param("SIM_LOSS_PCT=5") == (None, "SIM_LOSS_PCT", 5.0)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_cleanly_with_exit_0_and_release_the_ports(
    mock_process: Callable[..., Any], sig: int
) -> None:
    base = free_base(2)
    p = mock_process("--instances", "2", "--base-port", str(base))
    p.wait_port(base + 10)
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=255)
    try:
        hb = m.wait_heartbeat(timeout=5)
        assert hb is not None and m.target_system == 2
    finally:
        m.close()
    t = time.monotonic()
    assert p.stop(sig) == 0
    assert time.monotonic() - t < 3
    for i in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", base + 10 * i))


def test_parameters_survive_a_restart_of_the_process(
    mock_process: Callable[..., Any], tmp_path: Path
) -> None:
    base = free_base()
    args = ("--base-port", str(base), "--state-dir", str(tmp_path), "--speedup", "5", "-q")
    p = mock_process(*args)
    p.wait_port(base)
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255)
    try:
        m.wait_heartbeat(timeout=5)
        m.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", 7.5, mav.MAV_PARAM_TYPE_REAL32)
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert pv is not None and pv.param_value == 7.5
    finally:
        m.close()
    assert p.stop(signal.SIGTERM) == 0
    assert (tmp_path / "instance0" / "params.json").exists()
    p2 = mock_process(*args)
    p2.wait_port(base)
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255)
    try:
        m.wait_heartbeat(timeout=5)
        m.mav.param_request_read_send(1, 1, b"FS_GCS_TIMEOUT", -1)
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert pv is not None and pv.param_value == 7.5
    finally:
        m.close()


def test_udp_out_and_start_time_fault_params(mock_process: Callable[..., Any]) -> None:
    base = free_base()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
        u.bind(("127.0.0.1", 0))
        u.settimeout(3)
        p = mock_process(
            "--base-port",
            str(base),
            "--udp-out",
            f"127.0.0.1:{u.getsockname()[1]}",
            "--sysid-base",
            "7",
            "--param",
            "SIM_BIAS_Z=0.4",
            "-q",
        )
        data, peer = u.recvfrom(65536)
        parser = apm.MAVLink(None)
        parser.robust_parsing = True
        msgs = parser.parse_buffer(data) or []
        assert any(x.get_type() == "HEARTBEAT" and x.get_srcSystem() == 7 for x in msgs)
        # the UDP peer can talk back: ask for the start-time parameter
        tx = apm.MAVLink(None, 255, 190)
        u.sendto(
            bytes(apm.MAVLink_param_request_read_message(7, 1, b"SIM_BIAS_Z", -1).pack(tx)), peer
        )
        end = time.monotonic() + 5
        value = None
        while time.monotonic() < end and value is None:
            d, _ = u.recvfrom(65536)
            for x in parser.parse_buffer(d) or []:
                if x.get_type() == "PARAM_VALUE" and x.param_id == "SIM_BIAS_Z":
                    value = x.param_value
        assert value == pytest.approx(0.4)
        assert p.stop() == 0
