"""Zenoh security end to end with real processes: `swarm router` loads
deploy/zenoh/router-usrpwd-acl.json5 (user/password + the per-agent ACL); two agents in client
mode authenticate from swarm.toml [zenoh] and fly in formation through it; the monitor joins
as the operator; an unauthenticated session is refused; an authenticated agent cannot publish
under another agent's key."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from swarm_service.agent.runlog import read_records

from .conftest import MOCK, SWARM, Procs, free_port_block, free_ports

pytestmark = [pytest.mark.slow, pytest.mark.multiproc]

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
USERS = ("leader", "f1", "f2", "operator")


def _secrets(d: Path) -> Path:
    d.mkdir()
    for u in USERS:
        p = d / f"{u}.password"
        p.write_text(f"pw-{u}-{os.urandom(4).hex()}\n")
        p.chmod(0o600)
    users = d / "users.txt"
    users.write_text("".join(f"{u}:{(d / f'{u}.password').read_text().strip()}\n"
                             for u in USERS))  # fmt: skip
    users.chmod(0o600)
    return users


def _config(path: Path, mock_base: int, router_port: int, secrets: Path) -> Path:
    path.write_text(f"""version = 1
[swarm]
name = "demo"
state_dir = "{path.parent / "state"}"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{router_port}"]
lease_s = 1.0
user_password_file = "{secrets}/{{id}}.password"
[[agents]]
id = "leader"
role = "leader"
mavlink = "tcp:127.0.0.1:{mock_base}"
sysid = 1
[[agents]]
id = "f1"
role = "follower"
mavlink = "tcp:127.0.0.1:{mock_base + 10}"
sysid = 2
offset_m = 1.0
neighbours = ["leader"]
""")
    return path


def test_agents_fly_through_an_acl_router_and_outsiders_cannot_join_or_forge(
    tmp_path: Path, procs: Procs
) -> None:
    import zenoh

    from swarm_service.bus import (
        BusConfig,
        BusError,
        Mode,
        Role,
        State,
        SwarmWatcher,
        UserPasswordAuth,
        encode,
        parse_endpoint,
    )
    from swarm_service.bus.session import to_zenoh_config

    sec = tmp_path / "zenoh"
    users = _secrets(sec)
    router_cfg = tmp_path / "router.json5"
    router_cfg.write_text((DEPLOY / "zenoh" / "router-usrpwd-acl.json5").read_text()
                          .replace("/etc/swarm/zenoh/users.txt", str(users)))  # fmt: skip
    (rport,) = free_ports(1)
    base = free_port_block(2)
    cfg = _config(tmp_path / "swarm.toml", base, rport, sec)
    procs.start("router", [*SWARM, "router", "--config", str(router_cfg), "--listen",
                           f"tcp/127.0.0.1:{rport}", "--json", "--table-s", "0"],
                tmp_path / "router.log")  # fmt: skip
    procs.start("mock", [*MOCK, "--instances", "2", "--base-port", str(base), "--ready-delay",
                         "1", "--seed", "4", "--quiet"], tmp_path / "mock.log")  # fmt: skip
    time.sleep(1.0)
    agents = {a: procs.start(a, [*SWARM, "agent", "--config", str(cfg), "--id", a, "--log",
                                 str(tmp_path / f"{a}.jsonl")], tmp_path / f"{a}.log")
              for a in ("leader", "f1")}  # fmt: skip

    def tel(aid: str) -> list[dict]:
        f = tmp_path / f"{aid}.jsonl"
        return [r for r in read_records(f) if r["type"] == "telemetry"] if f.exists() else []

    def fly_until(t_s: float) -> None:
        deadline = time.monotonic() + 60
        while not (tel("f1") and tel("f1")[-1]["t_s"] >= t_s):
            for a, p in agents.items():
                assert p.poll() is None, (tmp_path / f"{a}.log").read_text()[-2000:]
            assert time.monotonic() < deadline, (tmp_path / "f1.log").read_text()[-2000:]
            time.sleep(0.5)

    fly_until(1.0)  # both airborne and publishing; the checks below run while they fly

    router = f"tcp/127.0.0.1:{rport}"
    members = ["leader", "f1"]
    # 1. An unauthenticated client is refused by the router: no session at all.
    outsider = BusConfig(mode=Mode.CLIENT, connect=(parse_endpoint(router),))
    with pytest.raises(BusError), SwarmWatcher(outsider, swarm="demo", members=members):
        pass
    # 2. The operator (authenticated) sees both agents, through the CLI monitor.
    mon = subprocess.run([*SWARM, "monitor", "--config", str(cfg), "--once", "--json",
                          "--duration-s", "10"], capture_output=True, text=True, timeout=40)
    assert mon.returncode == 0, mon.stdout[-2000:] + mon.stderr[-2000:]
    seen = {json.loads(ln).get("agent") for ln in mon.stdout.splitlines() if ln.startswith("{")}
    assert {"leader", "f1"} <= seen
    # 3. f2 authenticates correctly but forges the leader's state (sender "leader" on the
    #    leader's key, a valid payload, altitude 50 m): the router's ACL drops it.
    f2 = zenoh.open(to_zenoh_config(BusConfig(
        mode=Mode.CLIENT, connect=(parse_endpoint(router),),
        auth=UserPasswordAuth("f2", sec / "f2.password"))))  # fmt: skip
    op_cfg = BusConfig(mode=Mode.CLIENT, connect=(parse_endpoint(router),),
                       auth=UserPasswordAuth("operator", sec / "operator.password"))
    try:
        with SwarmWatcher(op_cfg, swarm="demo", members=members) as op:
            forged = f2.declare_publisher("swarm/demo/leader/state")
            own = f2.declare_publisher("swarm/demo/f2/state")
            forged_alt = []
            t_end = time.monotonic() + 3.0
            seq = int(time.time() * 1e6) + 10**12
            while time.monotonic() < t_end:
                seq += 1
                forged.put(encode(State(Role.LEADER, (50.0, 0.0), 0, 50.0, 0.0),
                                  sender="leader", seq=seq, sent_at_s=time.time()))
                own.put(b"junk")  # f2's own key is allowed; junk is dropped by receivers
                got = op.latest_state("leader")
                if got is not None:
                    forged_alt.append(got[0].body.altitude_m)
                time.sleep(0.05)
            assert forged_alt, "positive control: the operator receives the real leader"
            assert max(forged_alt) < 10.0, "a forged leader state got through"
            assert op.counters().dropped["malformed"] > 0  # f2's own key did get through
    finally:
        f2.close()
    # 4. f1 flew in formation on the leader's (real) states all along.
    fly_until(12.0)
    for p in agents.values():
        p.send_signal(signal.SIGTERM)
    for a, p in agents.items():
        assert p.wait(60) == 0, (tmp_path / f"{a}.log").read_text()[-2000:]
    t1 = tel("f1")
    e = np.array([r["formation_error_m"] for r in t1 if r["t_s"] >= 6.0
                  and r["formation_error_m"] is not None])  # fmt: skip
    assert e.size > 50
    rms = float(np.sqrt(np.mean(e**2)))
    print(f"f1 formation RMS through the ACL router: {rms * 100:.1f} cm; "
          f"max {np.abs(e).max():.2f} m")
    assert rms <= 0.075 and np.abs(e).max() < 1.0
    ev = [json.loads(ln) for ln in (tmp_path / "router.log").read_text().splitlines()
          if ln.startswith("{")]  # fmt: skip
    assert {e["agent"] for e in ev if e.get("event") == "join"} >= {"leader", "f1", "operator"}
    assert not any(r["type"] == "failsafe" for r in read_records(tmp_path / "f1.jsonl"))
