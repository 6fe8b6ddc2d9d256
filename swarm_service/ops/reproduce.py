"""``swarm reproduce``: print the paper's tables beside ours, optionally as JSON and plots."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm_service.agent.runlog import strict_dumps
from swarm_service.control.reproduce import Experiment


def _f(v: float, nd: int = 2) -> str:
    return "nan" if not math.isfinite(v) else (f"{v:.{nd}f}" if abs(v) < 1e6 else f"{v:.2e}")


def render_table(s: dict[str, Any]) -> str:
    """Human-readable tables: ours beside the paper's printed values."""
    lines: list[str] = []
    for key, title in (("drone", "Table 1 - drone (paper config)"),
                       ("robot", "Table 3 - terrestrial robot (one axis, as printed)")):
        d = s[key]
        paper = d["paper"]
        lines.append(title)
        lines.append(f"  {'algorithm':<26}{'p11':>10}{'p22':>10}{'p33':>10}{'p44':>10}"
                     f"{'rel err':>11}  notes")
        rows = [
            ("Schur (ours)", d["riccati"]["diag"], 0.0,
             f"CARE residual {d['riccati']['residual']:.1e}"),
            ("Schur (paper)", paper["riccati"], math.nan, ""),
            ("QR-solver (ours)", d["qr_solver"]["diag"], d["qr_solver"]["rel_err"],
             f"{d['qr_solver']['iterations']} iterations on {d['qr_solver']['data_s']:.0f} s, "
             f"Phi {d['qr_solver']['rows']}x{d['qr_solver']['unknowns']}"),
            ("QR-solver (paper)", paper["qr_solver"], math.nan, ""),
            ("RLS as printed (ours)", d["rls_paper"]["diag"], d["rls_paper"]["rel_err"],
             f"{d['rls_paper']['outcome']} after {d['rls_paper']['samples']} samples, "
             f"mu={d['rls_paper']['mu']}"),
            ("RLS converging (ours)", d["rls"]["diag"], d["rls"]["rel_err"],
             f"{d['rls']['samples']} samples to 1e-2, {d['rls']['policy_updates']} updates; "
             f"vs continuous P*: {d['rls']['rel_err_continuous']:.1e}"),
            ("RLS (paper)", paper["rls"], math.nan, ""),
        ]
        for name, diag, err, note in rows:
            lines.append(f"  {name:<26}" + "".join(f"{_f(v):>10}" for v in diag)
                         + f"{'' if not math.isfinite(err) else f'{err:.1e}':>11}  {note}")
        lines.append(f"  discrete P* (Ts={d['riccati']['Ts']} s) diag: "
                     + ", ".join(_f(v) for v in d["riccati"]["discrete_diag"]))
        lines.append("")
    fl = s["flops"]
    lines.append("Tables 2/4 - flops per gain update")
    lines.append(f"  QR-solver iteration: ours {fl['qr_solver']}  "
                 f"paper {fl['paper']['drone']['qr_solver']}"
                 f" (drone), {fl['paper']['robot']['qr_solver']} (robot)")
    lines.append(f"  RLS sample step:     ours {fl['rls']} (10 unknowns), {fl['rls_qpi']} "
                 f"(Q-function, 15)  paper {fl['paper']['drone']['rls']} / "
                 f"{fl['paper']['robot']['rls']}")
    lines.append("")
    fo = s["formation"]
    lines.append(f"Table 5 - 3-agent altitude scenario (formation = |error| <= "
                 f"{fo['threshold_cm']:.0f} cm)")
    lines.append(f"  {'algorithm':<14}{'time (s)':>10}{'error (cm)':>12}{'paper time':>12}"
                 f"{'paper cm':>10}")
    for k in ("qr_solver", "rls", "consensus"):
        lines.append(f"  {k:<14}{_f(fo[k]['time_s']):>10}{_f(fo[k]['error_cm']):>12}"
                     f"{fo['paper'][k]['time_s']:>12}{fo['paper'][k]['error_cm']:>10}")
    return "\n".join(lines)


def write_plots(exp: Experiment, out: Path) -> list[Path]:
    """PNGs like the paper's Figs. 3-11."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    idx = [0, 1, 2, 3]
    def p_panels(xs: list[int], Ps: list[Any], ref: Any, label: str, ref_label: str,
                 xlabel: str, title: str, path: Path, style: str) -> None:
        """Four panels: p11..p44 of ``Ps`` over ``xs`` against the reference diagonal."""
        fig, axs = plt.subplots(2, 2, figsize=(9, 6))
        for a, i in zip(axs.flat, idx, strict=True):
            a.plot(xs, [P[i, i] for P in Ps], style, label=label)
            a.axhline(ref[i, i], color="k", ls="--", label=ref_label)
            a.set_title(f"p{i + 1}{i + 1}")
            a.set_xlabel(xlabel)
        axs.flat[0].legend()
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)

    for key in ("drone", "robot"):
        hist = exp.qr_history[key]
        p_panels(list(range(1, len(hist) + 1)), hist, exp.p_star[key], "QR-solver", "Schur",
                 "iteration", f"{key}: QR-solver P entries (Figs. 3/8)",
                 out / f"{key}_qr_solver_P.png", "o-")
        rh = exp.rls_history[key]
        p_panels([k for k, _ in rh], [P for _, P in rh], exp.p_star[key + "_d"], "RLS (ours)",
                 "discrete P*", "sample", f"{key}: converging RLS learner P entries (Figs. 5/10)",
                 out / f"{key}_rls_P.png", ".-")
    fig, axs = plt.subplots(len(exp.runs), 1, figsize=(9, 3 * len(exp.runs)), sharex=True)
    for a, (name, r) in zip(np.atleast_1d(axs), exp.runs.items(), strict=True):
        a.plot(r.t, r.leader_alt, "k", label="leader")
        for i in range(r.follower_alt.shape[1]):
            a.plot(r.t, r.follower_alt[:, i], label=f"follower {i + 1}")
        a.set_title(f"{name}: altitudes (Figs. 4/6)")
        a.set_ylabel("m")
        a.legend(loc="upper right")
    np.atleast_1d(axs)[-1].set_xlabel("t [s]")
    fig.tight_layout()
    p = out / "formation_trajectories.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    return written


def main(as_json: bool, plots: str | None, seed: int = 1) -> int:
    import warnings

    from swarm_service.control.reproduce import reproduce

    print("swarm reproduce: running the paper's drone and robot experiments (about 30 s on "
          "2 cores) ...", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    with warnings.catch_warnings():
        # the literal learner overflows on purpose (it diverges); that is reported, not warned
        warnings.simplefilter("ignore", RuntimeWarning)
        summary, exp = reproduce(seed)
    print(f"swarm reproduce: done in {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    if plots:
        files = write_plots(exp, Path(plots))
        summary["plots"] = [str(f) for f in files]
    if as_json:
        print(strict_dumps(summary))
    else:
        print(render_table(summary))
        if plots:
            print(f"\nplots written to {plots}")
    return 0
