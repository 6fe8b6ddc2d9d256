"""A real swarm on this machine: ``sitl-mock`` with N vehicles and N ``swarm agent`` processes
(Zenoh peers on loopback), flown at a fixed rate; figures from a measurement window once every
drone is airborne.  Used for the control-tick figures (N = 3 at 10/20/50 Hz) and the scale
sweep (N = 3, 10, 20, 50, ... at 20 Hz).

What is measured, per run (window = ``--seconds`` after all agents fly plus ``--settle``):

* tick execution time: from the loop waking up to the tick returning (drain telemetry,
  consensus, control law, setpoint, publish, learner hand-off, logging), every tick of every
  follower in the window (the agents' ``timing`` record, written when their loop stops);
* position -> setpoint: from the newest LOCAL_POSITION_NED being read off the MAVLink socket
  to the setpoint that used it being written to the socket (``VehicleLink``);
* lateness: how late a tick started after its due time (scheduler wake-up delay);
* miss rate = (overrun ticks + skipped periods + learner deadline misses) / due periods, where
  an *overrun* tick ended after the next tick's due time, a *skipped* period is one that
  started more than a whole period late and was not run (no setpoint in it), a *learner
  deadline miss* is a gain update that did not finish within its budget (the previous gain was
  kept), and due periods = ticks run + periods skipped, over all agents;
* neighbour age: age of each neighbour state a follower used, since it was received (the
  agent's own figure, logged at 10 Hz);
* formation RMS: RMS over all followers of (altitude - offset - leader altitude), 10 Hz;
* CPU cores: sum over the mock and every agent of CPU time (user + system, /proc) divided by
  the window's wall time;
* memory: VmRSS and PSS (proportional set size: shared pages split between the processes that
  map them) of every agent, sampled mid-window.

    python bench/bench_swarm.py [--n 3] [--rate-hz 20] [--seconds 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from swarm_service.agent.runlog import read_records
from swarm_service.ops.demo import demo_config, pick_ports
from swarm_service.ops.supervisor import Supervisor, agent_argv, mock_argv

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (all its threads) [s]."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """CPU time [s] of each thread of a process, keyed by ``main`` (the control loop: the
    thread whose id is the pid) or the thread's name with digits dropped (zenoh's runtime
    threads are named; other Python threads, e.g. the learner, show as ``python``)."""
    out: dict[str, float] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                raw = f.read()
        except OSError:
            continue
        name = raw[raw.index("(") + 1:raw.rindex(")")]
        fields = raw.rsplit(")", 1)[1].split()
        key = "main" if tid == str(pid) else name.rstrip("0123456789-_") or name
        out[key] = out.get(key, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def memory_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, PSS) of a process [MB]."""
    rss = pss = math.nan
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    pss = int(line.split()[1]) / 1024
    except OSError:
        pass
    return rss, pss


def _records(run_dir: Path, aid: str) -> list[dict[str, Any]]:
    f = run_dir / "agents" / f"{aid}.jsonl"
    return read_records(f) if f.exists() else []


def _flying(run_dir: Path, aid: str) -> bool:
    f = run_dir / "agents" / f"{aid}.jsonl"
    if not f.exists():
        return False
    with open(f, encoding="utf-8", errors="replace") as fh:
        return any('"type":"telemetry"' in line for line in fh)


def _counter_at(tel: list[dict[str, Any]], wall: float, key: str) -> float:
    """Cumulative counter from the last telemetry record at or before ``wall``."""
    v = 0.0
    for r in tel:
        if r["t"] > wall:
            break
        v = float(r.get(key, 0) or 0)
    return v


class SwarmRun:
    """Owns a run folder, the mock and the agents of one measurement."""

    def __init__(self, n: int, rate_hz: float, learner: str, run_dir: Path,
                 seed: int = 1, profile: str | None = None,
                 experiment: tuple[str, ...] = ()) -> None:
        self.n, self.rate_hz, self.learner, self.run_dir = n, rate_hz, learner, run_dir
        self.period = 1.0 / rate_hz
        base, zports = pick_ports(n, n, random.Random(seed * 1000 + n))
        (run_dir / "agents").mkdir(parents=True, exist_ok=True)
        self.cfg_path = run_dir / "swarm.toml"
        self.cfg_path.write_text(demo_config(n, base, zports, run_dir / "state", learner,
                                             self.period))
        self.ids = ["leader"] + [f"f{i}" for i in range(1, n)]
        self.sup = Supervisor(report=lambda s: None, agent_grace_s=60.0 if profile else 1.0,
                              mock_grace_s=3.0)
        self.sup.add("sitl-mock", mock_argv(n, base, ready_delay_s=0.0, seed=seed),
                     run_dir / "mock.log", kind="mock")
        for aid in self.ids:
            argv = agent_argv(self.cfg_path, aid, run_dir / "agents" / f"{aid}.jsonl")
            if aid == profile:  # the main (control-loop) thread under cProfile
                argv[1:1] = ["-m", "cProfile", "-o", str(run_dir / f"{aid}.prof")]
            elif experiment:  # bench/agent_experiment.py applies a proposed change
                argv[1:3] = [str(Path(__file__).with_name("agent_experiment.py")), *experiment,
                             "--"]
            self.sup.add(aid, argv, run_dir / "agents" / f"{aid}.log")

    def pids(self) -> dict[str, int]:
        return {c.name: c.proc.pid for c in self.sup.children
                if c.proc is not None and c.proc.poll() is None}

    def start_and_wait_airborne(self, timeout_s: float) -> float:
        t0 = time.monotonic()
        self.sup.start_all()
        pending = list(self.ids)
        while pending:
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"not airborne within {timeout_s:.0f} s: {pending[:5]} "
                                   f"(logs in {self.run_dir})")
            pending = [a for a in pending if not _flying(self.run_dir, a)]
            for c in self.sup.children:
                if c.proc is not None and c.proc.poll() is not None:
                    raise RuntimeError(f"{c.name} exited with status {c.proc.returncode} "
                                       f"(log {c.log_path})")
            time.sleep(0.5)
        return time.monotonic() - t0

    def stop(self) -> None:
        """SIGTERM every agent, wait for its timing record, then stop everything (agents that
        are still landing after the grace period are killed: the landing is not measured)."""
        for c in self.sup.children:
            if c.kind == "agent" and c.proc is not None and c.proc.poll() is None:
                c.proc.send_signal(signal.SIGTERM)
        end = time.monotonic() + 20.0 + 0.2 * self.n
        pending = list(self.ids)
        while pending and time.monotonic() < end:
            pending = [a for a in pending
                       if not any(r.get("type") == "timing" for r in _records(self.run_dir, a))]
            time.sleep(0.2)
        self.sup.stop()


def measure(n: int, rate_hz: float, seconds: float, settle_s: float = 3.0,
            learner: str = "rls", run_dir: Path | None = None, seed: int = 1,
            profile: str | None = None,
            experiment: tuple[str, ...] = ()) -> dict[str, Any]:
    own_tmp = run_dir is None
    if run_dir is None:  # removed after a successful run, kept (named in the error) otherwise
        run_dir = Path(tempfile.mkdtemp(prefix=f"bench-swarm-{n}-"))
    run = SwarmRun(n, rate_hz, learner, run_dir, seed, profile, experiment)
    try:
        startup_s = run.start_and_wait_airborne(60.0 + 3.0 * n)
        time.sleep(settle_s)
        pids = run.pids()
        agent_pids = {k: v for k, v in pids.items() if k != "sitl-mock"}
        m0, w0 = time.monotonic(), time.time()
        c0 = {k: cpu_seconds(p) for k, p in pids.items()}
        t0 = {k: thread_cpu_seconds(p) for k, p in agent_pids.items()}
        time.sleep(seconds / 2)
        mem = [memory_mb(p) for p in agent_pids.values()]
        time.sleep(seconds / 2)
        c1 = {k: cpu_seconds(p) for k, p in pids.items() if k in c0}
        t1 = {k: thread_cpu_seconds(p) for k, p in agent_pids.items()}
        m1, w1 = time.monotonic(), time.time()
    finally:
        run.stop()
    wall = m1 - m0
    cpu = {k: (c1[k] - c0[k]) / wall for k in c1}
    by_thread: dict[str, float] = {}
    for k, th in t1.items():
        for name, v in th.items():
            by_thread[name] = by_thread.get(name, 0.0) + (v - t0.get(k, {}).get(name, 0.0)) / wall
    execs: list[float] = []
    lates: list[float] = []
    p2s: list[float] = []
    ages: list[float] = []
    fe: list[float] = []
    overruns = skipped = ticks = 0
    learner_misses = 0.0
    rates: list[float] = []
    leader_exec: list[float] = []
    missing: list[str] = []
    for aid in run.ids:
        recs = _records(run_dir, aid)
        timing = next((r for r in recs if r.get("type") == "timing"), None)
        if timing is None:
            missing.append(aid)
            continue
        tel = [r for r in recs if r.get("type") == "telemetry"]
        k_win = 0
        for s, e, la in zip(timing["start_s"], timing["exec_s"], timing["lateness_s"],
                            strict=True):
            if not m0 <= s < m1:
                continue
            k_win += 1
            over = e + la - run.period
            if over > 0:
                overruns += 1
                skipped += int(over // run.period)
            (leader_exec if aid == "leader" else execs).append(e)
            if aid != "leader":
                lates.append(la)
        ticks += k_win
        rates.append(k_win / wall)
        if aid != "leader":
            p2s += [d for s, d in timing["position_to_setpoint_s"] if m0 <= s < m1]
            learner_misses += (_counter_at(tel, w1, "deadline_misses")
                               - _counter_at(tel, w0, "deadline_misses"))
            for r in tel:
                if w0 <= r["t"] < w1:
                    if r.get("formation_error_m") is not None:
                        fe.append(float(r["formation_error_m"]))
                    ages += [float(v) for v in (r.get("neighbour_age_s") or {}).values()]
    due = ticks + skipped
    out: dict[str, Any] = {
        "n": n, "rate_hz": rate_hz, "learner": learner, "experiment": " ".join(experiment),
        "window_s": round(wall, 2),
        "startup_s": round(startup_s, 1),
        "miss_rate": (overruns + skipped + learner_misses) / due if due else math.nan,
        "overruns": overruns, "skipped": skipped, "learner_deadline_misses": int(learner_misses),
        "due_periods": due,
        "tick_p50_ms": _pct(execs, 0.5) * 1e3, "tick_p99_ms": _pct(execs, 0.99) * 1e3,
        "tick_max_ms": max(execs, default=math.nan) * 1e3,
        "leader_tick_p99_ms": _pct(leader_exec, 0.99) * 1e3,
        "lateness_p99_ms": _pct(lates, 0.99) * 1e3,
        "position_to_setpoint_p50_ms": _pct(p2s, 0.5) * 1e3,
        "position_to_setpoint_p99_ms": _pct(p2s, 0.99) * 1e3,
        "position_to_setpoint_max_ms": max(p2s, default=math.nan) * 1e3,
        "neighbour_age_p50_ms": _pct(ages, 0.5) * 1e3,
        "neighbour_age_p99_ms": _pct(ages, 0.99) * 1e3,
        "tick_rate_hz_min": min(rates, default=0.0),
        "formation_rms_m": math.sqrt(statistics.fmean(x * x for x in fe)) if fe else math.nan,
        "cpu_cores": sum(cpu.values()),
        "cpu_cores_mock": cpu.get("sitl-mock", math.nan),
        "cpu_cores_per_agent": (sum(v for k, v in cpu.items() if k != "sitl-mock") / (n or 1)),
        "agent_cpu_cores_by_thread": {k: round(v, 4) for k, v in
                                      sorted(by_thread.items(), key=lambda kv: -kv[1])},
        "rss_mb_per_agent": statistics.fmean(r for r, _ in mem) if mem else math.nan,
        "rss_mb_max": max((r for r, _ in mem), default=math.nan),
        "pss_mb_per_agent": statistics.fmean(p for _, p in mem) if mem else math.nan,
        "load_avg_1min_before": None,
    }
    if missing:
        out["agents_without_timing"] = missing
    if own_tmp:
        shutil.rmtree(run_dir, ignore_errors=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="3", help="drone counts, comma-separated (default 3)")
    ap.add_argument("--rate-hz", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window [s]")
    ap.add_argument("--settle", type=float, default=3.0, help="wait after take-off [s]")
    from swarm_service.agent.learners import KINDS

    ap.add_argument("--learner", default=KINDS[0], choices=KINDS)
    ap.add_argument("--keep", metavar="DIR", help="keep the run folders under DIR")
    ap.add_argument("--json", action="store_true", help="print only the JSON document")
    ap.add_argument("--experiment", default="", metavar="OPTS",
                    help="start every agent through bench/agent_experiment.py with these "
                         "options, e.g. '--neighbour-states' or '--switch-interval 0.0005'")
    ap.add_argument("--profile", metavar="AGENT", help="run AGENT (e.g. f1) under cProfile; the "
                    "profile goes to <run folder>/AGENT.prof (use with --keep)")
    a = ap.parse_args(argv)
    rows = []
    for n in (int(x) for x in a.n.split(",")):
        load = os.getloadavg()[0]
        rd = Path(a.keep) / f"n{n}-{a.rate_hz:g}hz" if a.keep else None
        row = measure(n, a.rate_hz, a.seconds, a.settle, a.learner, rd, profile=a.profile,
                      experiment=tuple(a.experiment.split()))
        row["load_avg_1min_before"] = round(load, 2)
        rows.append(row)
        if not a.json:
            print(json.dumps(row), file=sys.stderr)
    doc = {"bench": "swarm", "rows": rows}
    if a.json:
        print(json.dumps(doc))
        return 0
    print(f"{'n':>4} {'Hz':>4} {'miss %':>8} {'tick p50':>9} {'p99 ms':>7} {'pos->sp p99':>11} "
          f"{'late p99':>8} {'RMS cm':>7} {'cores':>6} {'RSS MB':>7} {'PSS MB':>7}")
    for r in rows:
        print(f"{r['n']:>4} {r['rate_hz']:>4g} {100 * r['miss_rate']:>8.3f} "
              f"{r['tick_p50_ms']:>9.2f} {r['tick_p99_ms']:>7.2f} "
              f"{r['position_to_setpoint_p99_ms']:>11.2f} "
              f"{r['lateness_p99_ms']:>8.2f} {100 * r['formation_rms_m']:>7.2f} "
              f"{r['cpu_cores']:>6.2f} {r['rss_mb_per_agent']:>7.1f} {r['pss_mb_per_agent']:>7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
