"""``swarm land``: ask one, several or every agent of a swarm to land, as the operator.

The command goes over Zenoh to each agent's ``cmd`` key (the ACL lets only operators publish
there).  An agent lands its drone, waits for the disarm and ends; under ``swarm launch`` an
agent that ended with status 0 is not restarted.

How a target is handled (:class:`Landing`, a pure step driven by what the bus shows):

- it is *up* once its liveliness token or its command subscriber has been seen, at any time
  since ``swarm land`` joined the bus; its command goes out as soon as it is up, to every
  target at once (the leader's waits only until each follower target is sent or skipped: a
  leader that lands first drags its formation down with it);
- a target not up within ``--discover-s`` has already ended or never started: it is skipped,
  and said so;
- a target that was sent its command has *landed and ended* once both its liveliness token and
  its command subscriber are gone.

Exit status: 0 when every target that was up took the command and ended within
``--timeout-s``; 1 when one was still up then, or when no target was up at all (nothing
landed: a wrong ``--connect`` or swarm name looks the same); 2 for bad options.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import IO, Any

from swarm_service.errors import ConfigError

DESCRIPTION = ("Send a land command to agents of the swarm over Zenoh (as the user "
               "'operator'), then wait until each has landed and ended.")

DISCOVER_S = 3.0
"""Default time for a target to show up (liveliness or command subscriber) before it is
skipped as not running [s]."""
PROGRESS_S = 5.0
"""Period of the "waiting for ..." line while agents land [s]."""
POLL_S = 0.05


def add_parser(subparsers: Any) -> None:
    """Add ``land`` to the ``swarm`` subcommands."""
    from swarm_service.ops.cliargs import positive_seconds
    from swarm_service.ops.monitor import add_connection_args

    p = subparsers.add_parser("land", help="land one, several or every drone (over Zenoh)",
                              description=DESCRIPTION)
    add_connection_args(p, what="land")
    p.add_argument("--id", action="append", default=[], metavar="AGENT", dest="targets",
                   help="agent to land (repeatable; default: every member, leader last)")
    p.add_argument("--timeout-s", type=positive_seconds, default=90.0, metavar="S",
                   help="how long to wait for the agents to land and end (default 90)")
    p.add_argument("--discover-s", type=positive_seconds, default=DISCOVER_S, metavar="S",
                   help="how long a target may take to show up on the bus before it is "
                        f"skipped as not running (default {DISCOVER_S:g})")
    p.add_argument("--no-wait", action="store_true",
                   help="send the commands and exit without waiting for the agents to end")


def _targets(requested: list[str], members: tuple[str, ...], leader: str | None) -> list[str]:
    for t in requested:
        if t not in members:
            raise ConfigError(f"--id {t!r}: not a member of the swarm ({', '.join(members)})")
    chosen = list(dict.fromkeys(requested)) if requested else list(members)
    # followers first: a leader that lands first drags its formation down with it
    return sorted(chosen, key=lambda a: a == leader)


@dataclass
class Landing:
    """The decisions of one ``swarm land``: pure, driven by :meth:`step` on any clock."""

    targets: list[str]
    """In sending order: followers first, the leader last."""
    leader: str | None
    started_s: float
    discover_s: float
    seen: set[str] = field(default_factory=set)
    """Targets whose liveliness token or command subscriber was ever seen."""
    sent: dict[str, float] = field(default_factory=dict)
    ended: dict[str, float] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)

    def _resolved(self, t: str) -> bool:
        return t in self.sent or t in self.skipped

    def step(self, now: float, alive: Iterable[str], listening: Iterable[str]
             ) -> tuple[list[str], list[str]]:
        """Take what the bus shows at ``now`` [s]: the targets whose liveliness token and whose
        command subscriber are present.  Returns (targets to send the command to now, lines
        to print)."""
        present = set(alive) | set(listening)
        self.seen |= present & set(self.targets)
        send: list[str] = []
        lines: list[str] = []
        if now - self.started_s >= self.discover_s:
            for t in self.targets:
                if not self._resolved(t) and t not in self.seen:
                    self.skipped.append(t)
                    lines.append(f"{t}: not running (no liveliness token and no command "
                                 f"subscriber within {self.discover_s:g} s): already ended or "
                                 "never started; skipped")
        for t in self.targets:  # the leader comes last, so the followers are decided first
            if self._resolved(t) or t not in self.seen:
                continue
            if t == self.leader and not all(self._resolved(f) for f in self.targets
                                            if f != self.leader):
                continue
            self.sent[t] = now
            send.append(t)
            lines.append(f"{t}: land sent")
        for t, at in self.sent.items():
            if t not in self.ended and t not in present:
                self.ended[t] = now
                lines.append(f"{t}: landed and ended after {now - at:.1f} s")
        return send, lines

    def all_sent(self) -> bool:
        return all(self._resolved(t) for t in self.targets)

    def done(self) -> bool:
        return self.all_sent() and all(t in self.ended for t in self.sent)

    def waiting(self) -> list[str]:
        return [t for t in self.sent if t not in self.ended]

    def finish(self, timeout_s: float) -> tuple[int, list[str]]:
        """Exit status and the closing lines once the loop stopped."""
        lines = [f"{t}: still up {timeout_s:g} s after its land command" for t in self.waiting()]
        if not self.sent:
            lines.append("no target was running: nothing landed")
            return 1, lines
        return (1 if lines else 0), lines


def run(args: argparse.Namespace, out: IO[str] | None = None) -> int:
    """``swarm land``.  Raises :class:`SwarmError` for bad options (the CLI prints it)."""
    from swarm_service.bus import Command, CommandName, SwarmWatcher
    from swarm_service.ops.monitor import resolve_connection

    stream = out if out is not None else sys.stdout
    for flag, v in (("--timeout-s", args.timeout_s), ("--discover-s", args.discover_s)):
        if not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"{flag}: expected a number > 0, found {v}")
    swarm, members, bus = resolve_connection(args)
    leader = None
    if args.config:
        from swarm_service import config

        leader = config.load(args.config).leader.id
    targets = _targets(args.targets, members, leader)

    def say(lines: list[str]) -> None:
        for line in lines:
            print(line, file=stream, flush=True)

    with SwarmWatcher(bus, swarm=swarm, members=members) as w:
        plan = Landing(targets, leader, time.monotonic(), args.discover_s)
        command = Command(CommandName.LAND, {"why": "swarm land"})
        deadline = time.monotonic() + args.discover_s + args.timeout_s
        next_progress = time.monotonic() + PROGRESS_S
        while time.monotonic() < deadline:
            now = time.monotonic()
            alive = w.alive() | {e.agent for e in w.take_membership_events() if e.joined}
            send, lines = plan.step(now, alive, [t for t in targets if w.command_listened(t)])
            for t in send:
                w.send_command(t, command, timeout_s=0.0)
            say(lines)
            if plan.done() or (args.no_wait and plan.all_sent()):
                break
            if now >= next_progress and plan.waiting():
                say([f"waiting for {', '.join(plan.waiting())} to land and end "
                     f"({now - plan.started_s:.0f} s)"])
                next_progress = now + PROGRESS_S
            time.sleep(POLL_S)
        if args.no_wait:
            return 0 if plan.sent else 1
        rc, lines = plan.finish(args.timeout_s)
        say(lines)
        return rc
