"""``swarm`` command line.  Subcommands import their modules lazily so that ``swarm agent``
does not pay for plotting or scipy it does not use."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from swarm_service.errors import SwarmError


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarm",
        description="Drone-swarm altitude control: learners, agents, operations.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    r = sub.add_parser("reproduce", help="re-run the paper's computational experiments offline",
                       description="Run the paper's drone and robot experiments and print our "
                                   "figures beside the paper's (Tables 1-5).")
    r.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    r.add_argument("--plots", metavar="DIR", help="write PNG figures like Figs. 3-11 to DIR")
    r.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    try:
        if args.cmd == "reproduce":
            from swarm_service.ops import reproduce

            return reproduce.main(args.json, args.plots, args.seed)
    except SwarmError as e:
        print(f"swarm {args.cmd}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
