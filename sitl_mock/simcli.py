"""``swarm sim`` / ``python -m sitl_mock.swarmsim``: seeded flights on simulated time, their
figures, their distribution, and a run folder ``swarm report`` reads.

Per follower (the JSON contract of issue #16): formation RMS error after the first
:data:`SETTLE_S`, time to formation (``swarm report``'s rule: 2 s RMS within 5 cm), time to the
first accepted update, updates accepted / rejected (by reason), deadline misses, and against
the *true* model of the simulated vehicle (:func:`sitl_mock.model.vertical_model`, the
first-order lag that best fits the mock, with the vehicle's parameters at the end of the
flight): ``gain_rel_err`` = ‖K − K*‖/‖K*‖ and ``cost_excess`` = J(K)/J(K*) − 1, with
``J(K) = tr P_K`` the cost of the final gain from a unit initial state spread (null when K
does not stabilise the true model).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from sitl_mock.simbus import BusModel
from sitl_mock.swarmsim import FAULTS, Fault, Flight, ParamChange, parse_fault, simulate
from swarm_service import config as swarm_config
from swarm_service.agent.runlog import strict_dumps
from swarm_service.config import SwarmConfig
from swarm_service.errors import ConfigError

SETTLE_S = 10.0
"""Seconds after the agents start that the formation RMS leaves out (their first approach)."""
FORMATION_WINDOW_S = 2.0
FORMATION_THRESHOLD_M = 0.05


# -- figures ------------------------------------------------------------------------------

@lru_cache(maxsize=16)
def _true_model(params: tuple[tuple[str, float], ...], period_s: float) -> tuple[float, float]:
    from sitl_mock.model import vertical_model

    m = vertical_model(dict(params), period_s)
    return float(m["tau_s"]), float(m["input_gain"])


def true_gain_and_cost(cfg: SwarmConfig, params: dict[str, float]) -> tuple[Any, Any, Any]:
    """``(K*, (Ā, B̄), (Q̄, R̄))`` of the vehicle the mock is with ``params``."""
    from swarm_service.agent.problem import build_problem, model_with_input_gain
    from swarm_service.control.riccati import dare

    tau, beta = _true_model(tuple(sorted(params.items())), cfg.timing.period_s)
    pr = model_with_input_gain(build_problem(cfg, tau), beta)
    Ad, Bd = pr.discrete
    return dare(Ad, Bd, pr.Qd, pr.Rd).K, (Ad, Bd), (pr.Qd, pr.Rd)


def cost_excess(K: Any, K_star: Any, model: tuple[Any, Any], weights: tuple[Any, Any]
                ) -> float | None:
    """J(K)/J(K*) − 1 with J = tr P_K on the true model; None if K does not stabilise it."""
    from swarm_service.control.hdp import lyapunov_value

    Ad, Bd = model
    K = np.asarray(K, float).reshape(K_star.shape)
    if max(abs(np.linalg.eigvals(Ad - Bd @ K))) >= 1.0:
        return None
    J = float(np.trace(lyapunov_value(Ad, Bd, *weights, K)))
    J_star = float(np.trace(lyapunov_value(Ad, Bd, *weights, K_star)))
    return J / J_star - 1.0


def time_to_formation(t: Sequence[float], e: Sequence[float]) -> float | None:
    """First time from which the trailing :data:`FORMATION_WINDOW_S` RMS stays within
    :data:`FORMATION_THRESHOLD_M` to the end (None: never or not at the end)."""
    from swarm_service.ops.report import time_to_formation as rule

    if len(t) < 2:
        return None
    v = rule(np.asarray(t, float), np.asarray(e, float))
    return None if math.isnan(v) else round(v, 2)


def follower_figures(flight: Flight, aid: str, params: dict[str, float]) -> dict[str, Any]:
    """One follower's figures (the module docstring says what each is)."""
    recs = flight.records[aid]
    tel = [(t - flight.t0, f) for kind, t, f in recs if kind == "telemetry"]
    K = np.asarray(tel[-1][1]["K"] if tel else [], float)
    lag = next((f for kind, _, f in recs if kind == "lag_identified"), None)
    return {
        "id": aid,
        **formation_figures(tel),
        **gain_figures([f for kind, _, f in recs if kind == "gain"], tel),
        **true_model_figures(flight.cfg, K, params),
        "plant_changes": [round(t - flight.t0, 2) for kind, t, _ in recs
                          if kind == "plant_change"],
        "failsafe_modes": sorted({f["mode"] for kind, _, f in recs if kind == "failsafe"}),
        "landed": any(kind == "land" for kind, _, _ in recs),
        "starts": flight.starts[aid],
        "lag_s": lag["tau_s"] if lag else None,
        "K": [round(float(k), 4) for k in K],
    }


def formation_figures(tel: Sequence[tuple[float, dict[str, Any]]]) -> dict[str, Any]:
    """Formation RMS after :data:`SETTLE_S`, time to formation, lowest altitude."""
    late = [f for t, f in tel if t >= SETTLE_S]
    err = [f["formation_error_m"] for f in late]
    if not err:
        return {"formation_rms_error_m": None, "time_to_formation_s": None,
                "lowest_altitude_m": None}
    return {"formation_rms_error_m": round(math.sqrt(sum(x * x for x in err) / len(err)), 5),
            "time_to_formation_s": time_to_formation(
                [t for t, _ in tel], [f["formation_error_m"] for _, f in tel]),
            "lowest_altitude_m": round(min(f["altitude_m"] for f in late), 3)}


def gain_figures(gains: Sequence[dict[str, Any]],
                 tel: Sequence[tuple[float, dict[str, Any]]]) -> dict[str, Any]:
    """Updates accepted and rejected (by reason), the first one's time, deadline misses."""
    accepted = [g for g in gains if g["accepted"]]
    rejected: dict[str, int] = {}
    for g in gains:
        if not g["accepted"]:
            rejected[g["reason"]] = rejected.get(g["reason"], 0) + 1
    return {"time_to_first_update_s": round(accepted[0]["t_s"], 2) if accepted else None,
            "gain_updates_accepted": len(accepted),
            "gain_updates_rejected": len(gains) - len(accepted),
            "rejected_by_reason": dict(sorted(rejected.items())),
            "deadline_misses": int(tel[-1][1].get("deadline_misses", 0)) if tel else 0}


def true_model_figures(cfg: SwarmConfig, K: Any, params: dict[str, float]) -> dict[str, Any]:
    """``cost_excess`` and ``gain_rel_err`` of the gain flown last, on the true model."""
    K_star, model, weights = true_gain_and_cost(cfg, params)
    if K.size != K_star.size:
        return {"cost_excess": None, "gain_rel_err": None}
    rel = float(np.linalg.norm(K - K_star.ravel()) / np.linalg.norm(K_star))
    return {"cost_excess": _round(cost_excess(K, K_star, model, weights)),
            "gain_rel_err": _round(rel)}


def _round(x: float | None, digits: int = 5) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, digits)


def _final_params(aid: str, params: dict[str, dict[str, float]],
                  changes: Sequence[ParamChange], faults: Sequence[Fault]) -> dict[str, float]:
    """The vehicle's parameters (beyond its defaults) at the end of the flight."""
    p = dict(params.get(aid, {}))
    for c in changes:
        if c.agent == aid:
            p[c.name] = c.value
    if any(f.name == "payload" and f.agent == aid for f in faults):
        p["SIM_MASS_PCT"] = -30.0
    return {k: v for k, v in p.items() if k.startswith("SIM_") or k.startswith("PSC_")
            or k.startswith("MOT_")}


# -- one flight, many flights ---------------------------------------------------------------

@dataclass(frozen=True)
class Job:
    config_text: str
    overrides: tuple[swarm_config.Override, ...]
    seed: int
    duration_s: float
    params: dict[str, dict[str, float]]
    changes: tuple[ParamChange, ...]
    faults: tuple[Fault, ...]
    bus: BusModel
    run_dir: Path | None


def run_job(job: Job) -> dict[str, Any]:
    """One seeded flight: its document (and its run folder, when asked)."""
    cfg = load_job_config(job.config_text, job.overrides)
    t_wall = time.perf_counter()
    state = job.run_dir / "state" if job.run_dir else None
    flight = simulate(cfg, job.seed, job.duration_s, params=job.params,
                      changes=job.changes, faults=job.faults, bus=job.bus, state_dir=state)
    wall = time.perf_counter() - t_wall
    doc: dict[str, Any] = {
        "seed": job.seed, "drones": len(cfg.agents), "duration_s": job.duration_s,
        "faults": [f"{f.name}@{f.t_s:g}:{f.agent}+{f.duration_s:g}" for f in job.faults],
        "bus": {"lost": flight.bus_lost, "delivered": flight.bus_delivered},
        "followers": [follower_figures(flight, a.id, _final_params(a.id, job.params,
                                                                    job.changes, job.faults))
                      for a in cfg.agents if a.role != "leader"],
        "run_dir": str(job.run_dir) if job.run_dir else None,
        "wall_s": round(wall, 2), "speedup": round((job.duration_s + 15.0) / wall, 1),
    }
    if job.run_dir is not None:
        write_run_dir(job.run_dir, job.config_text, flight, doc)
    return doc


def write_run_dir(run_dir: Path, config_text: str, flight: Flight, doc: dict[str, Any]) -> None:
    """``swarm.toml``, ``agents/<id>.jsonl`` (written by the agents' own run log, ``t`` on a
    simulated wall clock from 2026-01-01) and ``summary.json``: what ``swarm report`` reads."""
    from swarm_service.agent.runlog import RunLog

    base = 1767225600.0
    (run_dir / "agents").mkdir(parents=True, exist_ok=True)
    (run_dir / "swarm.toml").write_text(config_text)
    now = [0.0]  # the replayed record's time

    def clock() -> float:
        return now[0]

    def wall_clock() -> float:
        return base + now[0]

    for aid, recs in flight.records.items():
        log = RunLog(run_dir / "agents" / f"{aid}.jsonl", aid, clock=clock,
                     wall_clock=wall_clock)
        for kind, t, fields in recs:
            now[0] = t
            log.write(kind, **fields)
        log.close()
    (run_dir / "summary.json").write_text(strict_dumps(_without_wall(doc), indent=1,
                                                     sort_keys=True) + "\n")


def _without_wall(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k not in ("wall_s", "speedup")}


def spread(values: Sequence[float]) -> dict[str, float] | None:
    """Median, p95 and max (None for no values)."""
    if not values:
        return None
    a = np.asarray(values, float)
    return {"median": round(float(np.median(a)), 5), "p95": round(float(np.percentile(a, 95)),
                                                                  5),
            "max": round(float(a.max()), 5)}


def stats(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    fs = [f for r in runs for f in r["followers"]]
    return {
        "cost_excess": spread([f["cost_excess"] for f in fs if f["cost_excess"] is not None]),
        "time_to_first_update_s": spread([f["time_to_first_update_s"] for f in fs
                                          if f["time_to_first_update_s"] is not None]),
        "formation_rms_error_m": spread([f["formation_rms_error_m"] for f in fs
                                         if f["formation_rms_error_m"] is not None]),
        "followers_without_update": sum(f["gain_updates_accepted"] == 0 for f in fs),
        "follower_flights": len(fs),
        "unstable_on_true_model": sum(f["cost_excess"] is None for f in fs),
    }


# -- command line -----------------------------------------------------------------------------

def build_parser(prog: str = "swarm sim") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Fly the swarm on simulated time against the mock's vehicles (the agents' "
                    "own ticks, learners, failsafes and gain stores; the bus in memory) and "
                    "print each follower's learning and formation figures.  Same seed and "
                    "flags, same output (but wall_s and speedup).",
        epilog="faults (--fault NAME[@T][:AGENT][+D]): " + "; ".join(
            f"{k}: {v}" for k, v in FAULTS.items()))
    p.add_argument("--config", help="a swarm config (default: swarm demo's, --drones drones)")
    p.add_argument("--drones", type=int, default=None, help="with no --config (default 3)")
    p.add_argument("--duration", type=float, default=90.0,
                   help="seconds of formation flight (default 90)")
    p.add_argument("--learner", default=None, help="learner kind (config's by default)")
    p.add_argument("--period-s", type=float, default=None, help="control period [s]")
    p.add_argument("--inject-learner-delay-ms", type=float, default=None,
                   help="added to every learner step's modelled compute time")
    p.add_argument("--seed", type=int, default=1, help="first seed (default 1)")
    p.add_argument("--seeds", type=int, default=1, help="number of seeded flights")
    p.add_argument("--jobs", type=int, default=0, help="processes (default: the cores)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME[@T][:AGENT][+D]")
    p.add_argument("--set", action="append", default=[], metavar="AGENT.NAME=VALUE",
                   help="a vehicle parameter before take-off, e.g. f1.PSC_ACCZ_I=0")
    p.add_argument("--at", action="append", default=[], metavar="T:AGENT.NAME=VALUE",
                   help="a vehicle parameter T s into the formation flight")
    p.add_argument("--bus-latency-ms", type=float, default=2.0)
    p.add_argument("--bus-jitter-ms", type=float, default=0.0)
    p.add_argument("--bus-loss", type=float, default=0.0, help="fraction of copies lost")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="write run folders here (swarm report reads them)")
    p.add_argument("--json", action="store_true", help="one JSON document")
    return p


def parse_assignment(text: str) -> tuple[str, str, float]:
    """``AGENT.NAME=VALUE`` (e.g. ``f1.PSC_ACCZ_I=0``) as ``(agent, name, value)``."""
    target, sep, value = text.partition("=")
    agent, dot, name = target.partition(".")
    if not (sep and dot and agent and name):
        raise ValueError(f"{text!r}: expected AGENT.NAME=VALUE")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{text!r}: the value must be finite")
    return agent, name, v


def parse_change(text: str) -> ParamChange:
    """``T:AGENT.NAME=VALUE``: set the parameter ``T`` seconds into the formation flight."""
    t, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(f"{text!r}: expected T:AGENT.NAME=VALUE")
    t_s = float(t)
    if not (math.isfinite(t_s) and t_s >= 0):
        raise ValueError(f"{text!r}: the time must be >= 0 s")
    return ParamChange(t_s, *parse_assignment(rest))


def config_text(args: argparse.Namespace) -> str:
    """The config flown: ``--config``'s file, or ``swarm demo``'s for ``--drones`` (with
    ``--learner`` and ``--period-s`` written into it)."""
    if args.config:
        if args.drones is not None:
            raise ConfigError("--drones: not with --config (the config names its drones)")
        return Path(args.config).read_text()
    from swarm_service.ops.demo import demo_config

    n = 3 if args.drones is None else args.drones
    if not 2 <= n <= 64:
        raise ConfigError(f"--drones: expected 2..64 on simulated time, found {n}")
    ports = list(range(17447, 17447 + n))  # never opened: the bus is in memory
    return demo_config(n, 5760, ports, Path("state"), args.learner or "rls",
                       args.period_s or 0.05)


def cli_overrides(a: argparse.Namespace) -> tuple[swarm_config.Override, ...]:
    """The flags that override config keys, checked by the config's own rules."""
    return tuple(swarm_config.Override(key, v, flag) for flag, key, v in (
        ("--learner", "learner.kind", a.learner), ("--period-s", "timing.period_s", a.period_s),
        ("--inject-learner-delay-ms", "learner.inject_delay_ms", a.inject_learner_delay_ms),
    ) if v is not None)


def load_job_config(text: str, overrides: Sequence[swarm_config.Override]) -> SwarmConfig:
    cfg = swarm_config.parse(swarm_config.tomllib.loads(text))
    return swarm_config.with_overrides(cfg, overrides) if overrides else cfg


def main(argv: Sequence[str] | None = None, prog: str = "swarm sim") -> int:
    p = build_parser(prog)
    a = p.parse_args(argv)
    if not (a.duration > 0 and a.seeds >= 1 and a.jobs >= 0):
        p.error("--duration must be > 0, --seeds >= 1 and --jobs >= 0")
    try:
        text = config_text(a)
        overrides = cli_overrides(a)
        cfg = load_job_config(text, overrides)
        params: dict[str, dict[str, float]] = {}
        for s in a.set:
            agent, name, value = parse_assignment(s)
            params.setdefault(agent, {})[name] = value
        changes = tuple(parse_change(s) for s in a.at)
        faults = tuple(parse_fault(s, cfg) for s in a.fault)
        bus = BusModel(a.bus_latency_ms / 1e3, a.bus_jitter_ms / 1e3, a.bus_loss)
        unknown = ({*params} | {c.agent for c in changes}) - {ag.id for ag in cfg.agents}
        if unknown:
            raise ValueError(f"no such agent: {', '.join(sorted(unknown))}")
    except (OSError, ConfigError, ValueError, swarm_config.tomllib.TOMLDecodeError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    jobs = [Job(text, overrides, s, a.duration, params, changes, faults, bus,
                (a.run_dir / f"seed-{s}") if a.run_dir else None)
            for s in range(a.seed, a.seed + a.seeds)]
    for j in jobs:
        if j.run_dir is not None:
            shutil.rmtree(j.run_dir, ignore_errors=True)
    t0 = time.perf_counter()
    if len(jobs) == 1:
        runs = [run_job(jobs[0])]
    else:
        with ProcessPoolExecutor(a.jobs or None) as ex:
            runs = list(ex.map(run_job, jobs))
    wall = time.perf_counter() - t0
    if len(runs) == 1:
        doc = runs[0]
    else:
        flown = sum(r["duration_s"] + 15.0 for r in runs)
        doc = {"runs": runs, "stats": stats(runs), "wall_s": round(wall, 2),
               "speedup": round(flown / wall, 1)}
    print(strict_dumps(doc, sort_keys=True) if a.json else render(doc))
    return 0


def render(doc: dict[str, Any]) -> str:
    """The documents as a table (one line per follower per seed), then the statistics."""
    runs = doc.get("runs", [doc])
    out = []
    for r in runs:
        faults = f"; faults {', '.join(r['faults'])}" if r["faults"] else ""
        out.append(f"seed {r['seed']}: {r['drones']} drones, {r['duration_s']:g} s "
                   f"({r['speedup']:g}x real time){faults}")
        out += [f"  {f['id']:<6} " + "  ".join(f"{k} {_cell(f[k])}" for k in (
            "formation_rms_error_m", "time_to_first_update_s", "gain_updates_accepted",
            "gain_updates_rejected", "deadline_misses", "cost_excess", "gain_rel_err"))
            for f in r["followers"]]
    if "stats" in doc:
        out.append(f"over {len(runs)} seeds ({doc['speedup']:g}x real time): "
                   + strict_dumps(doc["stats"], sort_keys=True))
    return "\n".join(out)


def _cell(v: Any) -> str:
    return "-" if v is None else f"{v:g}" if isinstance(v, float) else str(v)


if __name__ == "__main__":
    sys.exit(main())  # run by `swarm sim`
