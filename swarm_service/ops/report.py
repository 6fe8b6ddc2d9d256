"""Run records: the summary of a finished (or running) swarm run and its plots.

A run folder holds ``swarm.toml`` (the config used), ``agents/<id>.jsonl`` (each agent's run
log, see :mod:`swarm_service.agent.runlog`) and, once written, ``events.jsonl`` (all agents'
telemetry and gain events merged in time order), ``summary.json`` and ``plots/*.png``.
``swarm report RUN_DIR`` recomputes all of it from the logs alone.
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_service.agent.runlog import read_records, strict_dumps

FORMATION_THRESHOLD_M = 0.05
"""A follower is in formation while its 2 s moving RMS formation error is <= 5 cm."""
WINDOW_S = 2.0


def load_logs(run_dir: Path) -> dict[str, list[dict[str, Any]]]:
    logs: dict[str, list[dict[str, Any]]] = {}
    for f in sorted((run_dir / "agents").glob("*.jsonl")):
        logs[f.stem] = one_time_base(read_records(f))
    return logs


def one_time_base(recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records with ``t_s`` on one time base for the whole run.

    An agent counts ``t_s`` from its own take-off (or take-over); a restarted agent (kill -9
    under the supervisor) starts again at 0.  Every record also carries the wall time ``t``
    it was written at, so ``t_s`` becomes seconds since the *first* flight's time zero:
    ``t − (t − t_s)`` of the first record that has both.  Records without a wall time keep
    theirs.
    """
    base: float | None = None
    for r in recs:
        t, ts = r.get("t"), r.get("t_s")
        if isinstance(t, (int, float)) and isinstance(ts, (int, float)):
            base = float(t) - float(ts)
            break
    if base is None:
        return recs
    out = []
    for r in recs:
        t, ts = r.get("t"), r.get("t_s")
        if isinstance(t, (int, float)) and isinstance(ts, (int, float)):
            r = {**r, "t_s": float(t) - base, "t_s_agent": ts}
        out.append(r)
    return out


def _telemetry(recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in recs if r.get("type") == "telemetry" and isinstance(r.get("t_s"), float)]


def time_to_formation(t: np.ndarray, e: np.ndarray) -> float:
    """First time after which the moving RMS of ``e`` over ``WINDOW_S`` stays within the
    threshold until the end; NaN if never."""
    if len(t) < 3:
        return math.nan
    rms = np.empty(len(t))
    j = 0
    acc = 0.0
    for i in range(len(t)):
        acc += e[i] ** 2
        while t[i] - t[j] > WINDOW_S:
            acc -= e[j] ** 2
            j += 1
        rms[i] = math.sqrt(max(acc, 0.0) / (i - j + 1))
    bad = rms > FORMATION_THRESHOLD_M
    bad[t < t[0] + WINDOW_S] = True  # the first window is not yet a full window
    if bad[-1]:
        return math.nan
    idx = np.nonzero(bad)[0]
    return float(t[idx[-1] + 1]) if idx.size else float(t[0])


def mock_vertical_model(period_s: float, mass_pct: float = 0.0) -> dict[str, Any] | None:
    """The first-order lag that best fits sitl_mock's vertical response (its defaults; with
    ``mass_pct``: SIM_MASS_PCT), asked of the mock itself through its command line
    (``python -m sitl_mock.model --json``; see ``sitl_mock/model.py``), so that the service
    never reads the mock's insides.  None when the mock is not installed or fails."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "sitl_mock.model", "--json", "--period-s", repr(period_s)]
    if mass_pct:
        argv += ["--param", f"SIM_MASS_PCT={mass_pct!r}"]
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=True)
        model = json.loads(r.stdout)
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return model if isinstance(model, dict) else None


def mock_true_gain(cfg_path: Path, mass_pct: float = 0.0) -> np.ndarray | None:
    """Riccati gain of the vehicle sitl_mock really is (:func:`mock_vertical_model`: the
    lag and input gain fitted to its response; with ``mass_pct`` = SIM_MASS_PCT the vehicle
    whose mass changed), with the config's weights and period."""
    try:
        from swarm_service import config
        from swarm_service.agent.problem import build_problem, model_with_input_gain
        from swarm_service.control.riccati import dare
    except ImportError:
        return None
    cfg = config.load(cfg_path)
    model = mock_vertical_model(cfg.timing.period_s, mass_pct)
    if model is None:
        return None
    pr = build_problem(cfg, float(model["tau_s"]))
    beta = float(model["input_gain"])
    true = model_with_input_gain(pr, beta) if pr.A.shape[0] == 3 else pr.with_(B=pr.B * beta)
    return np.asarray(dare(*true.discrete, true.Qd, true.Rd).K)


def _start_record(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """The agent's first ``start`` record (role, K*, period), ``{}`` if it never started."""
    return next((r for r in recs if r.get("type") == "start"), {})


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def formation_error_series(tel: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, formation_error_m)`` of the telemetry records that carry an error (an agent
    without a reference yet reports none)."""
    valid = [r for r in tel if r.get("formation_error_m") is not None]
    return (np.array([r["t_s"] for r in valid]),
            np.array([r["formation_error_m"] for r in valid]))  # fmt: skip


def leader_summary(aid: str, tel: list[dict[str, Any]]) -> dict[str, Any]:
    """How well the leader tracked its altitude profile; ``{}`` before its first telemetry."""
    if not tel:
        return {}
    _, err = formation_error_series(tel)
    return {"id": aid, "tracking_rms_error_m": _rms(err), "flight_s": tel[-1]["t_s"]}


def formation_section(t: np.ndarray, e: np.ndarray) -> dict[str, Any]:
    """Time to formation and the RMS error from then on; a follower that never got there is
    judged on the second half of its flight.

    ``in_formation``: the follower met the rule within the run, i.e. it got there and then
    held formation for at least one full window (:data:`WINDOW_S`) before its flight ended.
    One that got there in the last moments (30.7 s into a 31 s log) has not shown it holds."""
    tf = time_to_formation(t, e) if t.size else math.nan
    after = e[t >= tf] if math.isfinite(tf) else e[t >= (t[-1] / 2 if t.size else 0)]
    held = bool(math.isfinite(tf) and float(t[-1]) - tf >= WINDOW_S)
    return {"formation_rms_error_m": _rms(after), "time_to_formation_s": tf,
            "in_formation": held}


def gain_update_section(gains: list[dict[str, Any]]) -> dict[str, Any]:
    """Accepted and rejected gain updates, the rejections counted by reason in the order the
    reasons first occurred."""
    rejected: dict[str, int] = {}
    for g in gains:
        if not g.get("accepted"):
            rejected[g["reason"]] = rejected.get(g["reason"], 0) + 1
    return {"gain_updates_accepted": sum(1 for g in gains if g.get("accepted")),
            "gain_updates_rejected": sum(rejected.values()),
            "rejected_by_reason": rejected}  # fmt: skip


def deadline_section(last: dict[str, Any]) -> dict[str, Any]:
    """The learner's deadline record as the last telemetry reported it."""
    return {"deadline_misses": int(last.get("deadline_misses", 0)),
            "learner_frozen": bool(last.get("learner_frozen", False))}  # fmt: skip


def _relative_gain_error(K: np.ndarray, K_ref: np.ndarray) -> float:
    """``|K - K_ref| / |K_ref|`` (Frobenius), both flattened."""
    return float(np.linalg.norm(K - K_ref.ravel()) / np.linalg.norm(K_ref))


def gain_error_section(K: np.ndarray, K_star: np.ndarray) -> dict[str, Any]:
    """The flown gain against the nominal optimum ``K*`` the agent started from; NaN when
    either is missing or their shapes differ."""
    rel = _relative_gain_error(K, K_star) if K.size and K.size == K_star.size else math.nan
    return {"gain_rel_err": rel, "final_K": K.tolist(), "K_star": K_star.tolist()}


def true_model_section(K: np.ndarray, K_true: np.ndarray | None) -> dict[str, Any]:
    """The flown gain against the Riccati gain of the vehicle the mock really is (only for a
    run on the mock, see :func:`mock_true_gain`)."""
    if K_true is None or K.size != K_true.size:
        return {}
    return {"gain_rel_err_true_model": _relative_gain_error(K, K_true),
            "K_true_model": K_true.ravel().tolist()}  # fmt: skip


def follower_summary(aid: str, recs: list[dict[str, Any]],
                     K_true: np.ndarray | None) -> dict[str, Any]:
    """One follower's row of the summary, from its run log."""
    tel = _telemetry(recs)
    t, e = formation_error_series(tel)
    last = tel[-1] if tel else {}
    K = np.array(last.get("K", []), dtype=float)
    K_star = np.array(_start_record(recs).get("K_star", []), dtype=float).reshape(-1)
    return {
        "id": aid,
        **formation_section(t, e),
        **gain_update_section([r for r in recs if r.get("type") == "gain"]),
        **deadline_section(last),
        **gain_error_section(K, K_star),
        "flight_s": float(t[-1]) if t.size else 0.0,
        "tick_p99_ms": float(np.percentile([r["exec_ms"] for r in tel], 99)) if tel else 0.0,
        **true_model_section(K, K_true),
    }


def summarise(run_dir: Path) -> dict[str, Any]:
    """The run summary (the ``--json`` document of ``swarm demo``)."""
    logs = load_logs(run_dir)
    K_true = mock_true_gain(run_dir / "swarm.toml") if (run_dir / "mock.log").exists() else None
    followers = []
    leader: dict[str, Any] = {}
    for aid, recs in logs.items():
        if _start_record(recs).get("role") == "leader":
            leader = leader_summary(aid, _telemetry(recs)) or leader
        else:
            followers.append(follower_summary(aid, recs, K_true))
    reached = bool(followers) and all(f["in_formation"] for f in followers)
    return {"run_dir": str(run_dir), "followers": followers, "leader": leader,
            "formation_reached": reached,
            "threshold_m": FORMATION_THRESHOLD_M}


def merge_events(run_dir: Path) -> Path:
    """Write ``events.jsonl``: every agent's records, merged by wall time.

    Raises ``OSError`` when it cannot be written (a full disk); the temporary file is then
    removed and an ``events.jsonl`` already there is left as it was."""
    logs = load_logs(run_dir)
    recs = sorted((r for rs in logs.values() for r in rs), key=lambda r: r.get("t", 0.0))
    out = run_dir / "events.jsonl"
    tmp = out.with_suffix(".tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            for r in recs:
                f.write(strict_dumps(r, separators=(",", ":")) + "\n")
        tmp.replace(out)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return out


def write_plots(run_dir: Path) -> list[Path]:
    """The run's figures in ``plots/``, recomputed from the agents' logs."""
    logs = load_logs(run_dir)
    out = run_dir / "plots"
    out.mkdir(exist_ok=True)
    starts = {aid: _start_record(rs) for aid, rs in logs.items()}
    return [
        plot_altitudes(logs, out / "altitudes.png"),
        plot_formation_error(logs, starts, out / "formation_error.png"),
        plot_learned_p(logs, _p_star(run_dir), out / "learned_P.png"),
        plot_tick_times(logs, starts, out / "tick_times.png"),
    ]


def _figure(size: tuple[float, float]) -> tuple[Any, Any]:
    """A new figure and its axes on the Agg backend: plots are files, no display is used."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=size)


def plot_altitudes(logs: dict[str, list[dict[str, Any]]], path: Path) -> Path:
    """Every agent's altitude (solid) against its reference (dashed, same colour)."""
    fig, ax = _figure((10, 5))
    for aid, recs in logs.items():
        tel = _telemetry(recs)
        if not tel:
            continue
        t = [r["t_s"] for r in tel]
        (line,) = ax.plot(t, [r["altitude_m"] for r in tel], label=f"{aid}")
        ref = [r["reference_m"] if r.get("reference_m") is not None else np.nan for r in tel]
        ax.plot(t, ref, "--", color=line.get_color(), lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("altitude [m]")
    ax.set_title("altitudes (solid) against their references (dashed)")
    _legend(ax)
    return _save(fig, path)


def plot_formation_error(logs: dict[str, list[dict[str, Any]]],
                         starts: dict[str, dict[str, Any]], path: Path) -> Path:
    """Each follower's formation error [cm] with the in-formation band."""
    fig, ax = _figure((10, 4))
    for aid, recs in logs.items():
        if starts[aid].get("role") == "leader":
            continue
        tel = [r for r in _telemetry(recs) if r.get("formation_error_m") is not None]
        ax.plot([r["t_s"] for r in tel], [100 * r["formation_error_m"] for r in tel], label=aid)
    ax.axhspan(-100 * FORMATION_THRESHOLD_M, 100 * FORMATION_THRESHOLD_M, alpha=0.15,
               color="g", label="±5 cm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("formation error [cm]")
    ax.set_title("followers' formation error (altitude minus leader estimate + offset)")
    _legend(ax)
    return _save(fig, path)


_ENTRY_STYLES = (("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."))
"""Marker and line style per P entry: with one colour per agent, 10 series stay apart
without relying on colour alone."""


def learned_p_figure(logs: dict[str, list[dict[str, Any]]],
                     p_star: list[float] | None) -> Any:
    """Per accepted update, each diagonal entry's relative error against the nominal P*,
    ``|p_jj - p*_jj| / |p*_jj|``, on a log axis (or ``|p_jj|`` when P* is unknown): one
    colour per follower, one marker and line style per entry."""
    fig, ax = _figure((10, 5))
    colours = iter(f"C{i}" for i in range(100))
    for aid, recs in logs.items():
        gains = [r for r in recs if r.get("type") == "gain" and r.get("diag_P")
                 and r.get("accepted")]
        if not gains:
            continue
        colour = next(colours)
        t = np.array([g["t_s"] for g in gains])
        D = np.array([g["diag_P"] for g in gains], dtype=float)
        for j in range(D.shape[1]):
            ref = p_star[j] if p_star is not None and j < len(p_star) else None
            y = np.abs(D[:, j] - ref) / abs(ref) if ref else np.abs(D[:, j])
            marker, line = _ENTRY_STYLES[j % len(_ENTRY_STYLES)]
            ax.plot(t, np.maximum(y, 1e-6), marker=marker, ls=line, ms=4, color=colour,
                    label=f"{aid} p{j + 1}{j + 1}")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    if p_star is not None:
        ax.set_ylabel("|p_jj - p*_jj| / |p*_jj|  (relative error)")
        ax.set_title("learned P against the nominal P*: relative error per diagonal entry")
    else:
        ax.set_ylabel("|p_jj|")
        ax.set_title("learned P diagonal (P* unknown for this run)")
    ax.grid(True, which="major", alpha=0.3)
    _legend(ax, fontsize=7, ncol=4, loc="best")
    return fig


def plot_learned_p(logs: dict[str, list[dict[str, Any]]], p_star: list[float] | None,
                   path: Path) -> Path:
    """:func:`learned_p_figure` as a PNG."""
    return _save(learned_p_figure(logs, p_star), path)


def tick_times_figure(logs: dict[str, list[dict[str, Any]]],
                      starts: dict[str, dict[str, Any]]) -> Any:
    """Histogram of tick execution times, its axis scaled to the data; the deadline (the
    period) is a line when it falls inside, else an arrow at the edge saying how far off."""
    fig, ax = _figure((8, 4))
    period_ms = None
    data = {aid: [r["exec_ms"] for r in _telemetry(recs)] for aid, recs in logs.items()}
    top = max((max(v) for v in data.values() if v), default=0.0) * 1.1
    for aid, ms in data.items():
        if ms:
            ax.hist(ms, bins=np.linspace(0.0, top or 1.0, 60), alpha=0.5, label=aid, log=True)
        period_ms = (starts[aid].get("period_s") or 0.05) * 1e3
    if period_ms and period_ms <= top:
        ax.axvline(period_ms, color="r", label=f"deadline (period {period_ms:.0f} ms)")
    elif period_ms and top > 0:
        ax.set_xlim(0.0, top)
        ax.annotate(f"deadline {period_ms:.0f} ms →\n(longest tick {top / 1.1:.1f} ms)",
                    xy=(1.0, 0.9), xycoords="axes fraction", ha="right", va="top",
                    color="r", fontsize=9)
    ax.set_xlabel("tick execution time [ms]")
    ax.set_ylabel("ticks")
    ax.set_title("control tick execution time, every agent")
    _legend(ax)
    return fig


def plot_tick_times(logs: dict[str, list[dict[str, Any]]],
                    starts: dict[str, dict[str, Any]], path: Path) -> Path:
    """:func:`tick_times_figure` as a PNG."""
    return _save(tick_times_figure(logs, starts), path)


def _p_star(run_dir: Path) -> list[float] | None:
    try:
        from swarm_service import config
        from swarm_service.agent.problem import build_problem
        from swarm_service.control.riccati import dare

        pr = build_problem(config.load(run_dir / "swarm.toml"))
        return [float(v) for v in np.diag(dare(*pr.discrete, pr.Qd, pr.Rd).P)]
    except Exception:
        return None


def _legend(ax: Any, **kw: Any) -> None:
    """A legend when something is labelled: an empty one makes matplotlib warn on the
    terminal ("No artists with labels found"), e.g. for a demo stopped during start-up."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def render(summary: dict[str, Any]) -> str:
    """The human-readable summary."""
    lines = [f"run: {summary['run_dir']}"]
    ld = summary.get("leader") or {}
    if ld:
        rms_cm = 100 * ld["tracking_rms_error_m"]
        who = "leader" if ld["id"] == "leader" else f"leader {ld['id']}"  # not "leader leader"
        lines.append(f"{who}: profile tracking RMS {rms_cm:.1f} cm over "
                     f"{ld['flight_s']:.0f} s")
    hdr = (f"{'follower':<10}{'in formation':>13}{'RMS err':>9}{'updates':>9}{'rejected':>10}"
           f"{'misses':>8}{'|K-K*|/|K*|':>13}{'vs true':>9}  rejected by reason")
    lines.append(hdr)
    for f in summary["followers"]:
        tf = f["time_to_formation_s"]
        true = f.get("gain_rel_err_true_model")
        when = ("never" if not math.isfinite(tf)
                else f"{tf:.1f} s" if f.get("in_formation", True) else f"late {tf:.1f} s")
        lines.append(
            f"{f['id']:<10}{when:>13}"
            f"{100 * f['formation_rms_error_m']:>7.2f}cm{f['gain_updates_accepted']:>9}"
            f"{f['gain_updates_rejected']:>10}{f['deadline_misses']:>8}"
            f"{f['gain_rel_err']:>13.3f}{(f'{true:.3f}' if true is not None else '-'):>9}  "
            + (", ".join(f"{k} {v}" for k, v in sorted(f["rejected_by_reason"].items())) or "-"))
    lines.append("formation reached by every follower" if summary["formation_reached"]
                 else "formation NOT reached by every follower")
    return "\n".join(lines)


def report_main(run_dir: str, as_json: bool) -> int:
    """``swarm report RUN_DIR``."""
    from swarm_service.errors import ConfigError

    d = Path(run_dir)
    if not (d / "agents").is_dir():
        raise ConfigError(f"{d}: not a run folder (no agents/ logs)")
    summary = summarise(d)
    merge_events(d)
    summary["plots"] = [str(p) for p in write_plots(d)]

    (d / "summary.json").write_text(strict_dumps(summary, indent=1))
    print(strict_dumps(summary) if as_json else render(summary))
    return 0 if summary["formation_reached"] else 1
