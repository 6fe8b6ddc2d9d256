"""``swarm land``: ask one, several or every agent of a swarm to land, as the operator.

The command goes over Zenoh to each agent's ``cmd`` key (the ACL lets only operators publish
there).  An agent lands its drone, waits for the disarm and ends; under ``swarm launch`` an
agent that ended with status 0 is not restarted.  ``swarm land`` then waits until each
target's liveliness token is gone (the agent has ended) and says so per agent.

Exit status: 0 when every target took the command and ended in time; 1 when one could not be
reached or was still up at ``--timeout-s``; 2 for bad options.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import IO, Any

from swarm_service.errors import ConfigError

DESCRIPTION = ("Send a land command to agents of the swarm over Zenoh (as the user "
               "'operator'), then wait until each has landed and ended.")

REACH_S = 10.0
"""How long to wait for a target's command subscriber before calling it unreachable."""


def add_parser(subparsers: Any) -> None:
    """Add ``land`` to the ``swarm`` subcommands."""
    from swarm_service.ops.monitor import add_connection_args

    p = subparsers.add_parser("land", help="land one, several or every drone (over Zenoh)",
                              description=DESCRIPTION)
    add_connection_args(p, what="land")
    p.add_argument("--id", action="append", default=[], metavar="AGENT", dest="targets",
                   help="agent to land (repeatable; default: every member, leader last)")
    p.add_argument("--timeout-s", type=float, default=90.0, metavar="S",
                   help="how long to wait for the agents to land and end (default 90)")
    p.add_argument("--no-wait", action="store_true",
                   help="send the commands and exit without waiting for the agents to end")


def _targets(requested: list[str], members: tuple[str, ...], leader: str | None) -> list[str]:
    for t in requested:
        if t not in members:
            raise ConfigError(f"--id {t!r}: not a member of the swarm ({', '.join(members)})")
    chosen = list(dict.fromkeys(requested)) if requested else list(members)
    # followers first: a leader that lands first drags its formation down with it
    return sorted(chosen, key=lambda a: a == leader)


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    """``swarm land``.  Raises :class:`SwarmError` for bad options (the CLI prints it)."""
    from swarm_service.bus import Command, CommandName, SwarmWatcher
    from swarm_service.ops.monitor import resolve_connection

    stream = out if out is not None else sys.stdout
    if not (args.timeout_s > 0 and math.isfinite(args.timeout_s)):
        raise ConfigError(f"--timeout-s: expected a number > 0, found {args.timeout_s}")
    swarm, members, bus = resolve_connection(args)
    leader = None
    if args.config:
        from swarm_service import config

        leader = config.load(args.config).leader.id
    targets = _targets(args.targets, members, leader)
    failed = False
    with SwarmWatcher(bus, swarm=swarm, members=members) as w:
        sent: dict[str, float] = {}
        for t in targets:
            if w.send_command(t, Command(CommandName.LAND, {"why": "swarm land"}),
                              timeout_s=REACH_S):
                sent[t] = time.monotonic()
                print(f"{t}: land sent", file=stream, flush=True)
            else:
                failed = True
                print(f"{t}: not reachable (no agent listening within {REACH_S:g} s)",
                      file=stream, flush=True)
        if args.no_wait or not sent:
            return 1 if failed else 0
        deadline = time.monotonic() + args.timeout_s
        waiting = set(sent)
        seen: set[str] = set()
        while waiting and time.monotonic() < deadline:
            alive = w.alive()
            seen |= alive & waiting
            for t in sorted(waiting):
                if t in seen and t not in alive:
                    print(f"{t}: landed and ended after {time.monotonic() - sent[t]:.1f} s",
                          file=stream, flush=True)
                    waiting.discard(t)
            time.sleep(0.1)
        for t in sorted(waiting):
            failed = True
            why = ("still up" if t in seen
                   else "its liveliness was never seen, so its end cannot be confirmed")
            print(f"{t}: {why} after {args.timeout_s:g} s", file=stream, flush=True)
    return 1 if failed else 0
