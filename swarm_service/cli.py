"""``swarm`` command line.  Subcommands import their modules lazily so that ``swarm agent``
does not pay for plotting or scipy it does not use."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from swarm_service.agent.learners import KINDS
from swarm_service.errors import SwarmError
from swarm_service.ops.cliargs import bounded_int, positive_seconds

SEED = bounded_int(0, 2**32 - 1, " (numpy's seed range)")


def _version() -> str:
    """The installed distribution's version (pyproject.toml's, through its metadata)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm-service")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "(not installed)"


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line that names the flag and the reason (exit status 2); the usage
    is one ``--help`` away.  Subcommand parsers are of this class too (argparse's default)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="swarm",
        description="Drone-swarm altitude control: learners, agents, operations.")
    p.add_argument("--version", action="version", version=f"swarm {_version()}")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    r = sub.add_parser("reproduce", help="re-run the paper's computational experiments offline",
                       description="Run the paper's drone and robot experiments and print our "
                                   "figures beside the paper's (Tables 1-5).")
    r.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    r.add_argument("--plots", metavar="DIR", help="write PNG figures like Figs. 3-11 to DIR")
    r.add_argument("--seed", type=SEED, default=1, help="random seed (default 1)")

    a = sub.add_parser("agent", help="run one drone's controller process",
                       description="Fly one drone of the swarm: MAVLink to its autopilot, "
                                   "Zenoh to its neighbours, the learner in the loop.")
    a.add_argument("--config", required=True, metavar="FILE", help="swarm TOML file")
    a.add_argument("--id", required=True, metavar="NAME", help="this agent's id in the config")
    a.add_argument("--mavlink", metavar="CONN", help="override the agent's MAVLink connection")
    a.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="override the Zenoh connect endpoints (repeatable)")
    a.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="override the Zenoh listen endpoints (repeatable)")
    a.add_argument("--learner", choices=KINDS, help="override the learner kind")
    a.add_argument("--period-s", type=float, metavar="S", help="override the control period")
    a.add_argument("--inject-learner-delay-ms", type=float, metavar="MS",
                   help="test only: delay every learner step (shows the deadline fallback)")
    a.add_argument("--state-dir", metavar="DIR", help="gain store root (default: config)")
    a.add_argument("--log", metavar="FILE", help="run log (JSON lines)")
    a.add_argument("--quiet", action="store_true", help="no progress on stderr")

    d = sub.add_parser("demo", help="fly a simulated swarm end to end on embedded defaults",
                       description="Start sitl-mock and one agent per drone (Zenoh peers on "
                                   "loopback), fly the altitude scenario, land, summarise.")
    from swarm_service.ops.demo import MAX_DRONES

    d.add_argument("--drones", type=bounded_int(2, MAX_DRONES, " (a leader and a follower at "
                                                "least; one MAVLink SYSID each)"), default=3,
                   help=f"number of drones, 2-{MAX_DRONES} (default 3)")
    d.add_argument("--duration", type=positive_seconds, default=60.0, metavar="S",
                   help="flight time once airborne [s] (default 60)")
    d.add_argument("--learner", choices=KINDS, default=KINDS[0],
                   help=f"learner kind (default {KINDS[0]})")
    d.add_argument("--period-s", type=float, default=0.05, metavar="S",
                   help="control period (default 0.05)")
    d.add_argument("--inject-learner-delay-ms", type=float, metavar="MS",
                   help="test only: delay every learner step")
    d.add_argument("--run-dir", metavar="DIR", help="run folder (default runs/demo-<time>)")
    d.add_argument("--seed", type=SEED, help="seed for ports and the mock")
    d.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    d.add_argument("--no-live", action="store_true", help="no live view")

    la = sub.add_parser("launch", help="run and supervise every agent of a config",
                        description="Start one agent per drone (and the mock if asked), "
                                    "restart crashed agents, land everyone on SIGINT/SIGTERM.")
    la.add_argument("config", metavar="SWARM.TOML")
    la.add_argument("--with-mock", action="store_true", help="also start sitl-mock")
    la.add_argument("--run-dir", metavar="DIR", help="where logs go (default runs/<name>-<time>)")
    la.add_argument("--agent-arg", action="append", default=[], metavar="ARG",
                    help="extra argument for every agent (repeatable)")
    la.add_argument("--mock-param", action="append", default=[], metavar="[I:]NAME=V",
                    help="with --with-mock: set a mock parameter at start (repeatable), e.g. "
                         "SIM_LOSS_PCT=20 or 1:SIM_MASS_PCT=-30; GUID_TIMEOUT=1 is preset")

    from swarm_service.ops import router

    router.add_parser(sub)

    b = sub.add_parser("bench", help="measure learner cost, control tick, consensus, scale",
                       description="Run the programs under bench/ (learner cost, control tick "
                                   "at 10/20/50 Hz, consensus latency, the swarm-size sweep at "
                                   "20 Hz on sitl-mock, mock throughput) and print a table.")
    b.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    b.add_argument("--quick", action="store_true",
                   help="fewer repetitions, scale up to N = 10 (about two minutes)")
    b.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)
    b.add_argument("--output", metavar="FILE", help="also write the JSON document to FILE")
    b.add_argument("--from", dest="from_file", metavar="FILE",
                   help="measure nothing: re-derive and print a saved --output document")

    sm = sub.add_parser("sim", add_help=False,
                        help="the swarm on simulated time against the mock's vehicles "
                             "(seeded, ~10x real time; `swarm sim --help`)")
    sm.add_argument("sim_args", nargs=argparse.REMAINDER)

    rp = sub.add_parser("report", help="render the summary and plots of a run folder again")
    rp.add_argument("run_dir", metavar="RUN_DIR")
    rp.add_argument("--json", action="store_true")
    try:
        from swarm_service.ops import monitor
    except ImportError:  # pragma: no cover - the monitor module is optional at build time
        pass
    else:
        monitor.add_parser(sub)
        from swarm_service.ops import land

        land.add_parser(sub)
    return p


#: ``swarm agent`` flags that override a config key: (flag, argparse dest, config key).
#: Their values go through the config's own checks (:func:`swarm_service.config.with_overrides`).
AGENT_OVERRIDES = (
    ("--mavlink", "mavlink", "agent.mavlink"),
    ("--zenoh-connect", "zenoh_connect", "agent.zenoh_connect"),
    ("--zenoh-listen", "zenoh_listen", "agent.zenoh_listen"),
    ("--learner", "learner", "learner.kind"),
    ("--period-s", "period_s", "timing.period_s"),
    ("--inject-learner-delay-ms", "inject_learner_delay_ms", "learner.inject_delay_ms"),
)


def _agent(args: argparse.Namespace) -> int:
    from pathlib import Path

    from swarm_service import config
    from swarm_service.agent.runner import AgentOptions, run_agent

    cfg = config.load(args.config)
    cfg.agent(args.id)  # a clear error for an unknown id
    cfg = config.with_overrides(cfg, [
        config.Override(key, getattr(args, dest), flag)
        for flag, dest, key in AGENT_OVERRIDES if getattr(args, dest) not in (None, [], "")
    ], agent_id=args.id)
    opts = AgentOptions(args.id, Path(args.log) if args.log else None,
                        Path(args.state_dir) if args.state_dir else None, args.quiet)
    return run_agent(cfg, opts)


def _sim(argv: Sequence[str]) -> int:
    """``swarm sim``: the simulation lives with the mock (its vehicles) and runs as its own
    module, so that nothing in swarm_service imports sitl_mock; its flags are its own."""
    import subprocess

    return subprocess.call([sys.executable, "-m", "sitl_mock.simcli", *argv])


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:  # before argparse, which would take the flags as its own
        return _sim(argv[1:])
    args = _build_parser().parse_args(argv)
    try:
        if args.cmd == "reproduce":
            from swarm_service.ops import reproduce

            return reproduce.main(args.json, args.plots, args.seed)
        if args.cmd == "agent":
            return _agent(args)
        if args.cmd == "demo":
            from pathlib import Path

            from swarm_service.ops.demo import run_demo

            return run_demo(args.drones, args.duration, args.learner, args.period_s,
                            args.inject_learner_delay_ms,
                            Path(args.run_dir) if args.run_dir else None, args.json, args.seed,
                            live=not args.no_live)
        if args.cmd == "launch":
            from pathlib import Path

            from swarm_service.ops.demo import run_launch

            return run_launch(args.config, args.with_mock,
                              Path(args.run_dir) if args.run_dir else None, args.agent_arg,
                              args.mock_param)
        if args.cmd == "bench":
            from swarm_service.ops.bench import bench_main

            return bench_main(args.json, args.quick, args.smoke, args.output, args.from_file)
        if args.cmd == "report":
            from swarm_service.ops.report import report_main

            return report_main(args.run_dir, args.json)
        if args.cmd == "router":
            from swarm_service.ops import router

            return router.run(args)
        if args.cmd == "monitor":
            from swarm_service.ops import monitor

            return monitor.run(args)
        if args.cmd == "land":
            from swarm_service.ops import land

            return land.run(args)
    except SwarmError as e:
        print(f"swarm {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `swarm router --print-acl cfg | head`: the reader left early
        # Python's docs' recipe: point stdout at /dev/null so the exit flush stays quiet.
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return 2


if __name__ == "__main__":
    sys.exit(main())
