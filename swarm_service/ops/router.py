"""``swarm router``: a Zenoh router for the swarm's hosts, through the Python bindings, that
prints which agents join and leave (their liveliness tokens) and, periodically, who is there.

Output, one line per event (text, or one JSON object per line with ``--json``)::

    2026-12-14T01:02:03.456Z router 8f2c... listening on tcp/0.0.0.0:7447
    2026-12-14T01:02:05.120Z join  demo/f1
    2026-12-14T01:02:09.877Z leave demo/f1
    2026-12-14T01:02:13.000Z alive demo: f1 (8 s), f2 (12 s), leader (14 s)

SIGTERM or SIGINT closes the session (clients see the router go) and exits 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import IO, Any

from swarm_service.bus.router import AliveEvent
from swarm_service.errors import ConfigError

DESCRIPTION = ("Run a Zenoh router (no zenohd binary needed) for agents in client mode on "
               "other hosts; print the agents joining and leaving (liveliness) and a periodic "
               "table. --config takes the same json5 files as zenohd -c (deploy/zenoh/).")


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("router", help="run a Zenoh router with a liveliness view",
                              description=DESCRIPTION)
    p.add_argument("--config", metavar="FILE.json5",
                   help="zenoh config file (as for zenohd -c); mode is forced to router")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen endpoint, e.g. tcp/0.0.0.0:7447 (repeatable; replaces the "
                        "file's; default without a file: tcp/0.0.0.0:7447)")
    p.add_argument("--lease-s", type=float, metavar="S",
                   help="link lease: a silent client is dropped after this long (zenoh: 10 s)")
    p.add_argument("--swarm", metavar="NAME", help="show only this swarm's agents")
    p.add_argument("--table-s", type=float, default=10.0, metavar="S",
                   help="print who is alive every S seconds (default 10; 0: never)")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--print-acl", metavar="SWARM.TOML",
                   help="print the access_control object (json) for the swarm in SWARM.TOML "
                        "(each agent publishes only under its own key prefix) and exit")
    p.add_argument("--acl-subjects", choices=("auto", "user", "cert", "both"), default="auto",
                   help="with --print-acl: name agents by zenoh user name, by TLS certificate "
                        "common name (mTLS), or both; auto: what SWARM.TOML's [zenoh] uses "
                        "(user_password_file -> user, tls_mtls -> cert)")
    p.add_argument("--json5", action="store_true",
                   help="with --print-acl: print the commented json5 block of the "
                        "deploy/zenoh/*.json5 files (paste it over the file's access_control)")


def _stamp(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def event_line(ev: AliveEvent, as_json: bool) -> str:
    if as_json:
        return json.dumps({"t": ev.at_unix_s, "event": "join" if ev.joined else "leave",
                           "swarm": ev.swarm, "agent": ev.agent})
    return f"{_stamp(ev.at_unix_s)} {'join ' if ev.joined else 'leave'} {ev.swarm}/{ev.agent}"


def table_line(alive: dict[tuple[str, str], float], now: float, as_json: bool) -> str:
    if as_json:
        return json.dumps({"t": now, "event": "alive",
                           "agents": sorted(f"{s}/{a}" for s, a in alive)})
    if not alive:
        return f"{_stamp(now)} alive: none"
    swarms = sorted({s for s, _ in alive})
    parts = []
    for sw in swarms:
        who = sorted((a, t) for (s, a), t in alive.items() if s == sw)
        parts.append(f"{sw}: " + ", ".join(f"{a} ({now - t:.0f} s)" for a, t in who))
    return f"{_stamp(now)} alive " + "; ".join(parts)


def acl_subjects(choice: str, zenoh: Any) -> tuple[bool, bool]:
    """``(usernames, cert_common_names)`` for ``--acl-subjects`` over a ``[zenoh]`` table."""
    if choice == "auto":
        users = zenoh.user_password_file is not None
        certs = bool(zenoh.tls_mtls)
        return (users or not certs), certs
    return choice in ("user", "both"), choice in ("cert", "both")


def acl_json5(acl: Mapping[str, Any], generated_from: str, indent: str = "  ") -> str:
    """The ``access_control`` object as the commented json5 block of the deploy files (pure;
    ``generated_from`` names the call that built it)."""
    i1, i2, i3 = indent, indent * 2, indent * 3

    def v(x: object) -> str:
        return json.dumps(x)

    kinds = {k for sub in acl["subjects"] for k in sub if k != "id"}
    flag = {frozenset({"cert_common_names"}): " --acl-subjects cert",
            frozenset({"usernames", "cert_common_names"}): " --acl-subjects both"}.get(
        frozenset(kinds), "")
    lines = [
        f"{i1}// Generated from {generated_from};",
        f"{i1}// tests/unit/test_deploy_configs.py checks it still matches.  For another swarm or "
        "other",
        f"{i1}// agents, regenerate it: swarm router --print-acl /etc/swarm/swarm.toml{flag} "
        "--json5",
        f"{i1}access_control: {{",
        f"{i2}enabled: {v(acl['enabled'])},",
        f"{i2}default_permission: {v(acl['default_permission'])},",
        f"{i2}rules: [",
    ]
    for r in acl["rules"]:
        lines += [f"{i3}{{ id: {v(r['id'])}, permission: {v(r['permission'])}, "
                  f"flows: {v(r['flows'])},",
                  f"{i3}  messages: {v(r['messages'])},",
                  f"{i3}  key_exprs: {v(r['key_exprs'])} }},"]
    lines += [f"{i2}],", f"{i2}subjects: ["]
    for sub in acl["subjects"]:
        fields = ", ".join(f"{k}: {v(x)}" for k, x in sub.items())
        lines.append(f"{i3}{{ {fields} }},")
    lines += [f"{i2}],", f"{i2}policies: ["]
    for pol in acl["policies"]:
        lines.append(f"{i3}{{ id: {v(pol['id'])}, rules: {v(pol['rules'])}, "
                     f"subjects: {v(pol['subjects'])} }},")
    lines += [f"{i2}],", f"{i1}}},"]
    return "\n".join(lines) + "\n"


def acl_call(swarm: str, agents: list[str], operators: list[str], usernames: bool,
             certs: bool) -> str:
    """How :func:`acl_json5`'s header names the builder call."""
    extra = "" if (usernames, certs) == (True, False) else (
        f", usernames={usernames}, cert_common_names={certs}")
    return (f"swarm_service.bus.agent_acl({json.dumps(swarm)}, {json.dumps(agents)}, "
            f"{json.dumps(operators)}{extra})")


def run(args: argparse.Namespace, out: IO[str] | None = None,
        stop: threading.Event | None = None, wall: Callable[[], float] = time.time) -> int:
    from swarm_service.bus import parse_endpoints, validate_name
    from swarm_service.bus.router import RouterNode, load_router_config

    stream = out or sys.stdout
    if args.print_acl:
        from swarm_service import config
        from swarm_service.bus import agent_acl

        cfg = config.load(args.print_acl)
        users, certs = acl_subjects(getattr(args, "acl_subjects", "auto"), cfg.zenoh)
        ids, ops = [a.id for a in cfg.agents], list(cfg.zenoh.acl_operators)
        acl = agent_acl(cfg.name, ids, ops, usernames=users, cert_common_names=certs)
        if getattr(args, "json5", False):
            print(acl_json5(acl, acl_call(cfg.name, ids, ops, users, certs)), end="",
                  file=stream)
        else:
            print(json.dumps({"access_control": acl}, indent=2), file=stream)
        return 0
    if args.swarm is not None:
        try:
            validate_name("--swarm", args.swarm)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    if not args.table_s >= 0:
        raise ConfigError(f"--table-s: expected a number >= 0, found {args.table_s}")
    zc = load_router_config(Path(args.config) if args.config else None,
                            parse_endpoints(args.listen), args.lease_s)
    stop = stop or threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def emit(line: str) -> None:
        print(line, file=stream, flush=True)

    with RouterNode(zc, swarm=args.swarm, wall_clock=wall) as node:
        now = wall()
        eps = ", ".join(node.listen_endpoints()) or "(no listener)"
        emit(json.dumps({"t": now, "event": "start", "zid": node.zid, "listen": eps})
             if args.json else f"{_stamp(now)} router {node.zid} listening on {eps}")
        next_table = time.monotonic() + args.table_s
        while not stop.wait(0.1):
            for ev in node.take_events():
                emit(event_line(ev, args.json))
            if args.table_s > 0 and time.monotonic() >= next_table:
                next_table += args.table_s
                emit(table_line(node.alive(), wall(), args.json))
        for ev in node.take_events():
            emit(event_line(ev, args.json))
    now = wall()
    emit(json.dumps({"t": now, "event": "stop"}) if args.json else f"{_stamp(now)} router stopped")
    return 0
