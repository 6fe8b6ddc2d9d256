"""Run ``swarm agent`` with one of the changes the scale profile points at, applied from the
outside (the agent's code is untouched; these are measurements of proposals, not features):

* ``--switch-interval S``: ``sys.setswitchinterval(S)`` (Python's default hands the GIL over
  every 5 ms, so a tick waiting behind a zenoh callback thread can wait that long);
* ``--neighbour-states``: the agent's bus subscribes to the state keys of its configured
  neighbours and the leader only, instead of ``swarm/<swarm>/*/state`` (every agent's state:
  N-1 samples per period per agent, O(N²) for the swarm).  Static topologies only.

    python bench/agent_experiment.py [--switch-interval S] [--neighbour-states] -- agent ARGS

``bench_swarm.py --experiment ...`` starts every agent this way.
"""

from __future__ import annotations

import argparse
import sys


def _neighbour_states_only(cfg_path: str, agent_id: str) -> None:
    from swarm_service import config
    from swarm_service.bus import bus as busmod
    from swarm_service.bus.keys import Channel

    cfg = config.load(cfg_path)
    if cfg.topology.kind != "static":
        raise SystemExit("--neighbour-states: static topologies only")
    wanted = sorted(set(cfg.agent(agent_id).neighbours) | {cfg.leader.id} - {agent_id})
    original = busmod.AgentBus._subscribe

    def subscribe(self, session, key, on_accept):  # type: ignore[no-untyped-def]
        if key == self.keys.all_of(Channel.STATE):
            for other in wanted:
                original(self, session, self.keys.key(other, Channel.STATE), on_accept)
            return
        original(self, session, key, on_accept)

    busmod.AgentBus._subscribe = subscribe  # type: ignore[method-assign]


def main() -> int:
    if "--" not in sys.argv:
        raise SystemExit("usage: agent_experiment.py [options] -- agent ARGS")
    cut = sys.argv.index("--")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--switch-interval", type=float)
    ap.add_argument("--neighbour-states", action="store_true")
    a = ap.parse_args(sys.argv[1:cut])
    rest = sys.argv[cut + 1:]
    if a.switch_interval is not None:
        sys.setswitchinterval(a.switch_interval)
    if a.neighbour_states:
        _neighbour_states_only(rest[rest.index("--config") + 1], rest[rest.index("--id") + 1])
    from swarm_service.cli import main as cli_main

    return cli_main(rest)


if __name__ == "__main__":
    raise SystemExit(main())
