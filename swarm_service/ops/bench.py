"""``swarm bench``: run the programs under ``bench/`` and compose one document and a table.

The measuring code lives in ``bench/`` (each program runs standalone and prints its figures);
this module only plans the runs, launches each program in its own process with ``--json``,
and puts the figures together: learner cost, control tick at 10/20/50 Hz, consensus latency,
the scale sweep at 20 Hz, and the mock's throughput.

Plans (``--quick`` keeps the whole run under about two minutes on a 2-core machine; the hidden
``--smoke`` is for the test suite and measures almost nothing, only the shape):

=========  ===============  ================  =================  ==================
plan       learner repeats  tick window       scale N            mock vehicles
=========  ===============  ================  =================  ==================
full       5000             30 s, 3 drones    3,10,20,50 (+)     1,10,25,50,100
quick      1000             8 s, 3 drones     3,10               10,50
smoke      100              1 s, 2 drones     2                  2
=========  ===============  ================  =================  ==================

(+) the full plan goes on to 75, 100, ... while the last N still holds <= 0.1 % misses, then
tries the midpoint between the largest N that held and the smallest that did not.  The scale
row for the tick bench's N at 20 Hz is that tick run itself (same swarm, same rate).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_service.errors import SwarmError

MISS_RATE_LIMIT = 0.001
"""A swarm size "holds" at 20 Hz while at most 0.1 % of due periods miss a deadline."""
SCALE_RATE_HZ = 20.0
TICK_RATES_HZ = (10.0, 20.0, 50.0)
PAPER_RLS_FLOPS = 792
PAPER_QR_FLOPS = 1082


class BenchError(SwarmError, RuntimeError):
    """A bench program failed or printed no result."""


@dataclass(frozen=True)
class Plan:
    name: str
    learner_repeat: int
    tick_n: int
    tick_seconds: float
    tick_settle_s: float
    consensus_samples: int
    scale_n: tuple[int, ...]
    scale_seconds: float
    scale_settle_s: float
    extend: bool
    mock_counts: tuple[int, ...]
    mock_seconds: float


PLANS = {
    "full": Plan("full", 5000, 3, 30.0, 5.0, 2000, (3, 10, 20, 50), 20.0, 5.0, True,
                 (1, 10, 25, 50, 100), 8.0),
    "quick": Plan("quick", 1000, 3, 8.0, 2.0, 300, (3, 10), 8.0, 2.0, False, (10, 50), 3.0),
    "smoke": Plan("smoke", 100, 2, 1.0, 0.5, 50, (2,), 1.0, 0.5, False, (2,), 1.0),
}


def bench_dir() -> Path:
    """``bench/`` of the source checkout this package was imported from."""
    import swarm_service

    d = Path(swarm_service.__file__).resolve().parent.parent / "bench"
    if not (d / "bench_swarm.py").exists():
        raise BenchError(f"swarm bench runs the programs in the source checkout's bench/ "
                         f"folder; not found at {d}")
    return d


def run_program(name: str, args: list[str], timeout_s: float) -> dict[str, Any]:
    """Run ``bench/<name> <args> --json`` in its own interpreter; its last stdout line is the
    JSON document."""
    d = bench_dir()
    env = dict(os.environ)
    root = str(d.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    argv = [sys.executable, str(d / name), *args, "--json"]
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, env=env,
                           stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as e:
        raise BenchError(f"{name} did not finish within {timeout_s:.0f} s") from e
    lines = r.stdout.strip().splitlines()
    if r.returncode != 0 or not lines:
        raise BenchError(f"{name} {' '.join(args)} failed with status {r.returncode}: "
                         f"{r.stderr.strip()[-800:]}")
    try:
        doc = json.loads(lines[-1])
    except ValueError as e:
        raise BenchError(f"{name}: last line is not JSON: {lines[-1][:200]}") from e
    if not isinstance(doc, dict):
        raise BenchError(f"{name}: expected a JSON object, got {type(doc).__name__}")
    return doc


def machine() -> dict[str, Any]:
    model = "?"
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")),
                         "?")
    except OSError:
        pass
    import numpy

    return {"nproc": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "numpy": numpy.__version__, "platform": platform.platform(),
            "load_avg_1min_at_start": round(os.getloadavg()[0], 2), "nice": os.nice(0)}


def _swarm(n: int, rate_hz: float, seconds: float, settle_s: float) -> dict[str, Any]:
    doc = run_program("bench_swarm.py", ["--n", str(n), "--rate-hz", f"{rate_hz:g}",
                                         "--seconds", f"{seconds:g}", "--settle", f"{settle_s:g}"],
                      timeout_s=120.0 + 4.0 * n + seconds)
    rows = doc.get("rows")
    if not isinstance(rows, list) or len(rows) != 1:
        raise BenchError(f"bench_swarm.py: expected one row, got {rows!r:.200}")
    return dict(rows[0])


def _holds(row: dict[str, Any]) -> bool:
    return bool(row["miss_rate"] <= MISS_RATE_LIMIT)


def _fit(xs: list[float], ys: list[float]) -> tuple[float, float]:
    """Least-squares line ``y = a + b x``; (a, b)."""
    n = len(xs)
    if n < 2:
        return (math.nan, ys[0] / xs[0]) if n == 1 and xs[0] else (math.nan, math.nan)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx if sxx else math.nan
    return my - b * mx, b


def run(plan: Plan, progress: Any = None) -> dict[str, Any]:
    say = progress or (lambda s: None)
    t0 = time.monotonic()
    doc: dict[str, Any] = {"plan": plan.name, "machine": machine(),
                           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    say("learner: QR-RLS step and QR-solver iteration against numpy baselines")
    lr = run_program("bench_learner.py", ["--repeat", str(plan.learner_repeat)], 300.0)
    lr.setdefault("rls_flops_paper", PAPER_RLS_FLOPS)
    lr.setdefault("qr_solver_flops_paper", PAPER_QR_FLOPS)
    doc["learner"] = lr
    tick: dict[str, Any] = {}
    runs: dict[float, dict[str, Any]] = {}
    for hz in TICK_RATES_HZ:
        say(f"tick: {plan.tick_n} drones at {hz:g} Hz for {plan.tick_seconds:g} s")
        row = _swarm(plan.tick_n, hz, plan.tick_seconds, plan.tick_settle_s)
        runs[hz] = row
        tick[f"{hz:g}"] = {
            "p50_us": row["position_to_setpoint_p50_ms"] * 1e3,
            "p99_us": row["position_to_setpoint_p99_ms"] * 1e3,
            "max_us": row["position_to_setpoint_max_ms"] * 1e3,
            "exec_p50_us": row["tick_p50_ms"] * 1e3, "exec_p99_us": row["tick_p99_ms"] * 1e3,
            "exec_max_us": row["tick_max_ms"] * 1e3,
            "lateness_p99_us": row["lateness_p99_ms"] * 1e3,
            "miss_rate": row["miss_rate"], "n": row["n"],
            "what": "p50/p99/max: newest LOCAL_POSITION_NED read -> the setpoint using it "
                    "written; exec_*: whole tick; followers only",
        }
    doc["tick"] = tick
    say(f"consensus: {plan.consensus_samples} state samples over zenoh on loopback")
    cs = run_program("bench_consensus.py", ["--samples", str(plan.consensus_samples)], 120.0)
    r20 = runs[SCALE_RATE_HZ]
    doc["consensus"] = {"p50_ms": cs["p50_us"] / 1e3, "p99_ms": cs["p99_us"] / 1e3,
                        "max_ms": cs["max_us"] / 1e3, "samples": cs["samples"],
                        "lost": cs["lost"], "encode_us": cs["encode_us"],
                        "decode_us": cs["decode_us"],
                        "neighbour_age_p50_ms": r20["neighbour_age_p50_ms"],
                        "neighbour_age_p99_ms": r20["neighbour_age_p99_ms"],
                        "neighbour_age_what": "age since receipt of the neighbour state a "
                                              f"follower used, {plan.tick_n} drones at 20 Hz"}
    scale: list[dict[str, Any]] = []
    for n in plan.scale_n:
        if n == plan.tick_n:
            row = r20
        else:
            say(f"scale: {n} drones at 20 Hz for {plan.scale_seconds:g} s")
            row = _swarm(n, SCALE_RATE_HZ, plan.scale_seconds, plan.scale_settle_s)
        scale.append(row)
    if plan.extend:
        n = max(plan.scale_n)
        while _holds(scale[-1]) and n < 400:
            n = n + 25 if n < 100 else n + 50
            say(f"scale: {n} drones at 20 Hz (still holding)")
            scale.append(_swarm(n, SCALE_RATE_HZ, plan.scale_seconds, plan.scale_settle_s))
        held = [r["n"] for r in scale if _holds(r)]
        failed = [r["n"] for r in scale if not _holds(r) and r["n"] > max(held, default=0)]
        if held and failed and min(failed) - max(held) > 2:
            mid = (min(failed) + max(held)) // 2
            say(f"scale: {mid} drones at 20 Hz (between {max(held)} and {min(failed)})")
            scale.append(_swarm(mid, SCALE_RATE_HZ, plan.scale_seconds, plan.scale_settle_s))
    scale.sort(key=lambda r: r["n"])
    doc["scale"] = scale
    say(f"mock: vehicles one sitl-mock keeps in real time ({plan.mock_counts})")
    mk = run_program("bench_mock.py", ["--counts", ",".join(map(str, plan.mock_counts)),
                                       "--seconds", f"{plan.mock_seconds:g}"],
                     120.0 + 10.0 * len(plan.mock_counts) * (plan.mock_seconds + 6))
    doc["mock"] = {"max_real_time_vehicles": mk["max_real_time_vehicles_tried"],
                   "telemetry_hz": mk["telemetry_hz"], "rows": mk["rows"]}
    doc["elapsed_s"] = round(time.monotonic() - t0, 1)
    return derive(doc)


def growth(scale: list[dict[str, Any]], nproc: int) -> dict[str, Any]:
    """How CPU and memory grow with N, fitted on the rows where the machine still had spare
    cores (total CPU <= 75 % of the cores and every agent ticking at >= 95 % of the rate):
    a saturated row measures the machine's size, not the swarm's need."""
    import numpy as np

    free = [r for r in scale if r["cpu_cores"] <= 0.75 * nproc
            and r["tick_rate_hz_min"] >= 0.95 * r["rate_hz"]]
    ns = np.array([float(r["n"]) for r in free])
    cores = np.array([float(r["cpu_cores"]) for r in free])
    out: dict[str, Any] = {
        "fitted_on_n": [r["n"] for r in free],
        "cpu_cores_per_drone": {str(r["n"]): r["cpu_cores"] / r["n"] for r in scale},
        "rss_mb_per_agent": {str(r["n"]): r["rss_mb_per_agent"] for r in scale},
        "pss_mb_per_agent": {str(r["n"]): r["pss_mb_per_agent"] for r in scale},
    }
    if len(free) >= 3:  # cores = c0 + c1 N + c2 N²: the N² term is all-to-all traffic
        c = np.linalg.lstsq(np.vander(ns, 3, increasing=True), cores, rcond=None)[0]
        out["cpu_cores_fit"] = {"c0": float(c[0]), "c1_per_drone": float(c[1]),
                                "c2_per_drone2": float(c[2]),
                                "form": "cores = c0 + c1 N + c2 N^2"}
        out["cpu_cores_for_100_drones"] = float(c[0] + 100 * c[1] + 1e4 * c[2])
    elif len(free) >= 1:
        per = float(np.mean(cores / ns))
        out["cpu_cores_fit"] = {"c1_per_drone": per, "form": "cores = c1 N"}
        out["cpu_cores_for_100_drones"] = 100 * per
    return out


def derive(doc: dict[str, Any]) -> dict[str, Any]:
    """The figures computed from the measured rows: largest N that holds, growth, targets."""
    doc["max_drones_20hz"] = max((r["n"] for r in doc["scale"] if _holds(r)), default=0)
    doc["scale_growth"] = growth(doc["scale"], int(doc["machine"]["nproc"] or 1))
    doc["targets"] = targets(doc)
    return doc


def targets(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's targets against the figures measured."""
    lr, t20 = doc["learner"], doc["tick"].get("20", {})
    s3 = next((r for r in doc["scale"] if r["n"] == 3), doc["scale"][0])
    rss = s3["rss_mb_per_agent"]

    def row(name: str, target: str, value: float, unit: str, ok: bool) -> dict[str, Any]:
        return {"target": name, "aim": target, "measured": value, "unit": unit, "met": ok}

    return [
        row("RLS step median", "<= 20 us", lr["rls_step_us_median"], "us",
            lr["rls_step_us_median"] <= 20.0),
        row("RLS step flops", "<= 800", lr["rls_flops"], "flops", lr["rls_flops"] <= 800),
        row("control tick p99 (pos->setpoint), 20 Hz", "<= 1 ms",
            t20.get("p99_us", math.nan) / 1e3, "ms", t20.get("p99_us", math.inf) <= 1000),
        row(f"control tick p99 (whole tick), 20 Hz, {s3['n']} drones", "<= 1 ms",
            t20.get("exec_p99_us", math.nan) / 1e3, "ms",
            t20.get("exec_p99_us", math.inf) <= 1000),
        row("consensus latency p99", "<= 5 ms", doc["consensus"]["p99_ms"], "ms",
            doc["consensus"]["p99_ms"] <= 5.0),
        row("drones at 20 Hz with <= 0.1 % misses", ">= 100", doc["max_drones_20hz"], "drones",
            doc["max_drones_20hz"] >= 100),
        row(f"agent resident memory (mean, {s3['n']} drones)", "<= 60 MB", rss, "MB",
            rss <= 60.0),
    ]


def render(doc: dict[str, Any]) -> str:
    m, lr = doc["machine"], doc["learner"]
    out = [f"swarm bench ({doc['plan']}): {m['nproc']} x {m['cpu_model']}, python "
           f"{m['python']}, numpy {m['numpy']}, load {m['load_avg_1min_at_start']} at start, "
           f"{doc['elapsed_s']:.0f} s", "",
           "learner                          median us    p99 us   flops (paper)  vs numpy",
           f"  QR-RLS sample step            {lr['rls_step_us_median']:>9.1f} "
           f"{lr['rls_step_us_p99']:>9.1f} {lr['rls_flops']:>7} ({PAPER_RLS_FLOPS})"
           f"  {lr['baseline_ratio']:>7.2f}x covariance RLS",
           f"  QR-solver iteration {lr['qr_solver_shape'][0]}x{lr['qr_solver_shape'][1]:<7}"
           f"   {lr['qr_solver_iter_us_median']:>9.1f} {lr['qr_solver_iter_us_p99']:>9.1f} "
           f"{lr['qr_solver_flops']:>7} ({PAPER_QR_FLOPS})"
           f"  {lr['qr_solver_baseline_ratio']:>7.2f}x normal equations"]
    if "agent_learner_observe_us_median" in lr:
        out.append(f"  agent learner (rls) per sample "
                   f"{lr['agent_learner_observe_us_median']:>9.1f} "
                   f"{lr['agent_learner_observe_us_p99']:>9.1f}   (LSTD-Q, "
                   f"{lr['agent_learner_unknowns']} unknowns, incl. policy updates)")
    out += ["",
            "control tick (followers)  pos->setpoint p50/p99/max us    whole tick p50/p99/max us"
            "   late p99 us  miss %"]
    for hz, t in doc["tick"].items():
        out.append(f"  {hz:>3} Hz, {t['n']} drones      {t['p50_us']:>7.0f} {t['p99_us']:>7.0f} "
                   f"{t['max_us']:>7.0f}        {t['exec_p50_us']:>7.0f} {t['exec_p99_us']:>7.0f} "
                   f"{t['exec_max_us']:>7.0f}   {t['lateness_p99_us']:>9.0f}  "
                   f"{100 * t['miss_rate']:>6.3f}")
    c = doc["consensus"]
    out += ["", f"consensus: publish->receive p50 {c['p50_ms']:.3f} ms, p99 {c['p99_ms']:.3f} ms "
                f"({c['samples']} samples, {c['lost']} lost); neighbour state age when used "
                f"p50 {c['neighbour_age_p50_ms']:.1f} ms, p99 {c['neighbour_age_p99_ms']:.1f} ms",
            "", "scale at 20 Hz     miss %  overruns skipped lrn-miss  tick p99 ms  late p99 ms"
                "  RMS cm  CPU cores  RSS MB  PSS MB"]
    for r in doc["scale"]:
        out.append(f"  N = {r['n']:>4}      {100 * r['miss_rate']:>7.3f}  {r['overruns']:>8} "
                   f"{r['skipped']:>7} {r['learner_deadline_misses']:>8}  "
                   f"{r['tick_p99_ms']:>11.2f}  {r['lateness_p99_ms']:>11.2f}  "
                   f"{100 * r['formation_rms_m']:>6.1f}  {r['cpu_cores']:>9.2f}  "
                   f"{r['rss_mb_per_agent']:>6.1f}  {r['pss_mb_per_agent']:>6.1f}")
    g = doc["scale_growth"]
    fit = g.get("cpu_cores_fit", {})
    form = (f"{fit['c0']:.3f} + {fit['c1_per_drone']:.4f} N + {fit['c2_per_drone2']:.5f} N^2"
            if "c2_per_drone2" in fit else f"{fit.get('c1_per_drone', math.nan):.4f} N")
    out += [f"  largest N with <= 0.1 % misses at 20 Hz: {doc['max_drones_20hz']}",
            f"  CPU cores ~ {form} (fitted on N = {g['fitted_on_n']}, unsaturated rows); "
            f"100 drones would need ~{g.get('cpu_cores_for_100_drones', math.nan):.1f} cores",
            ""]
    mk = doc["mock"]
    out.append(f"mock: {mk['max_real_time_vehicles']} vehicles kept in real time (of "
               f"{[r['vehicles'] for r in mk['rows']]} tried; server CPU "
               + ", ".join(f"{r['vehicles']}: {r['server_cpu']:.2f}" for r in mk["rows"])
               + " cores)")
    out += ["", "targets"]
    for t in doc["targets"]:
        v = t["measured"]
        out.append(f"  {'met   ' if t['met'] else 'MISSED'} {t['target']:<52} aim {t['aim']:<9} "
                   f"measured {v:.4g} {t['unit']}")
    return "\n".join(out)


def _restore_nan(o: Any) -> Any:
    """null (a figure that could not be measured) back to NaN for the arithmetic."""
    if o is None:
        return math.nan
    if isinstance(o, dict):
        return {k: _restore_nan(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_restore_nan(v) for v in o]
    return o


def bench_main(as_json: bool, quick: bool, smoke: bool, output: str | None,
               from_file: str | None = None) -> int:
    plan = PLANS["smoke" if smoke else "quick" if quick else "full"]

    def progress(s: str) -> None:
        print(f"swarm bench: {s}", file=sys.stderr, flush=True)

    from swarm_service.agent.runlog import json_safe, strict_dumps

    if from_file:  # re-derive and print a saved document; measures nothing
        try:
            saved = json.loads(Path(from_file).read_text())
            raw = derive(_restore_nan(saved))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise BenchError(f"--from {from_file}: not a swarm bench document ({e})") from e
    else:
        raw = run(plan, progress)
    doc = json_safe(raw)  # NaN (nothing measured) -> null
    text = strict_dumps(doc)
    if output:
        Path(output).parent.mkdir(parents=True, exist_ok=True)
        Path(output).write_text(strict_dumps(doc, indent=1) + "\n")
    print(text if as_json else render(raw))
    return 0
