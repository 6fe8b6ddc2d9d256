"""How well the mock's vertical channel matches real ArduCopter SITL: replay and compare.

``python -m sitl_mock.fit`` replays the commanded acceleration of every trace in
``tests/data/sitl-traces/`` (recorded from ArduCopter SITL V4.7.0-dev, see the README there)
into a mock ``Vehicle`` — pure ``Vehicle.step``, no sockets, noise and gusts off — and prints
one table row per trace: the trace's vertical-speed RMS over the excitation + coast window, the
RMS of the mock's error against it, their ratio, and for steps the time to 63 % of the
commanded acceleration and the peak acceleration, real vs mock. ``--characterise`` prints
the mock's own small-signal figures (jerk, delay, frequency response) at default parameters.

The replay, per trace:

* the vehicle takes off to the trace's ``base_alt`` and hovers (a copy of one settled vehicle
  per altitude); it takes the trace's parameters (``params.json``: ``at_start``, or
  ``at_end_jerk50`` for the ``*_jerk50`` files, where the mock has them, except the hover
  throttle, which is the mock's own learned one); then for 3 s it flies a velocity target
  equal to the trace's vertical speed before its excitation (the real vehicle drifted by a
  few mm/s: an acceleration sub-mode keeps the climb rate it started with);
* from the trace's t = 0 the client's 50 Hz stream is replayed (``Trace.sent_at``): at each
  tick ``k·20 ms`` an acceleration-only target (type_mask 3135, afz = −a), the client's brake
  (a velocity target vz = 0, 3527), or nothing (``guid_timeout``'s silent 5 s). Steps and
  ``guid_timeout`` follow their programme in ``experiments.json``; the sweeps take the value
  ``a_cmd_up_mps2`` shows in the first row recorded after the tick;
* the mock's true vertical speed is read at the rows' times.

Measures (also the test's, ``tests/mock/test_mock_traces.py``):

* window: from the excitation start to the end of the coast (``guid_timeout``: 3 s to the
  end, which takes in the timeout, the brake and the hold; ``noise_floor``: its 20 s);
* ``vz RMS`` = √mean(vz_real²) over the window; ``RMS error`` = √mean((vz_mock − vz_real)²);
* acceleration = central difference of vz over ±2 samples (the same on both), the 63 % time
  interpolated between samples, from the step's start; the peak over the hold + 0.1 s.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sitl_mock.params import ParamStore
from sitl_mock.vehicle import Frame, Mode, Result, Vehicle
from sitl_mock.vertical import jerk_used

TRACE_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "sitl-traces"
ACCEL_ONLY = 3135
VEL_ONLY = 3527
TICK_S = 0.02
"""The recording client streamed its targets at 50 Hz."""
PHYSICS_HZ = 200.0
"""The mock's default physics/autopilot rate (``sitl-mock --physics-hz``)."""
RMS_RATIO_MAX = 0.15
STEP_REL_TOL = 0.20


@dataclass(frozen=True)
class Trace:
    name: str
    t_s: np.ndarray
    a_cmd: np.ndarray
    vz: np.ndarray
    layout: dict[str, object]
    params: dict[str, float]

    @property
    def is_step(self) -> bool:
        return "step_a_up" in self.layout

    @property
    def silent_nan(self) -> bool:
        """``nan`` means "nothing sent" (guid_timeout), not the velocity brake."""
        return self.name == "guid_timeout"

    def sent_at(self, tk: float) -> tuple[int, float] | None:
        """What the client sent at tick ``tk``: (type_mask, up value) or None (nothing).

        Steps and ``guid_timeout`` follow their programme in ``experiments.json`` (the step
        edges fall on ticks: 3.0 s, 3.0 s + hold); the sweeps, whose command changes every
        tick, take the first row recorded in the 20 ms after the tick (the recorder logged
        the value being sent when each sample arrived)."""
        lay = self.layout
        eps = 1e-9
        if self.is_step:
            t0 = float(lay["excitation_start_s"])  # type: ignore[arg-type]
            t_brake = t0 + float(lay["excitation_s"]) + float(lay["coast_s"])  # type: ignore[arg-type]
            if tk >= t_brake - eps:
                return (VEL_ONLY, 0.0)
            hold = float(lay["step_hold_s"])  # type: ignore[arg-type]
            on = t0 - eps <= tk < t0 + hold - eps
            return (ACCEL_ONLY, float(lay["step_a_up"]) if on else 0.0)  # type: ignore[arg-type]
        if isinstance(lay.get("segments"), str):
            for part in str(lay["segments"]).split(";"):
                m = re.match(r"\s*([\d.]+)-([\d.]+)\s+(.*)", part)
                if m and float(m[1]) - eps <= tk < float(m[2]) - eps:
                    what = m[3].strip()
                    if what.startswith("NOT STREAMING"):
                        return None
                    val = re.match(r"(?:afz=)?([+-]?[\d.]+)", what)
                    return (ACCEL_ONLY, float(val[1]) if val else 0.0)
            return (ACCEL_ONLY, 0.0)
        i = int(np.searchsorted(self.t_s, tk, side="right"))
        i = min(i, len(self.t_s) - 1)
        a = float(self.a_cmd[i] if self.t_s[i] <= tk + TICK_S else self.a_cmd[max(i - 1, 0)])
        if math.isnan(a):
            return None if self.silent_nan else (VEL_ONLY, 0.0)
        return (ACCEL_ONLY, a)

    def window(self) -> tuple[float, float]:
        """Excitation + coast [s]."""
        lay = self.layout
        if self.name == "guid_timeout":
            return 3.0, float(self.t_s[-1])
        t0 = float(lay["excitation_start_s"])  # type: ignore[arg-type]
        return t0, t0 + float(lay["excitation_s"]) + float(lay["coast_s"])  # type: ignore[arg-type]


def load_traces(directory: Path = TRACE_DIR) -> list[Trace]:
    """Every trace listed in ``experiments.json``, with the parameters it was flown with."""
    layouts = json.loads((directory / "experiments.json").read_text(encoding="utf-8"))
    params = json.loads((directory / "params.json").read_text(encoding="utf-8"))
    out = []
    for name in sorted(layouts):
        rows = list(csv.DictReader((directory / f"{name}.csv").open(encoding="utf-8")))
        t = np.array([float(r["t_s"]) for r in rows])
        a = np.array([float(r["a_cmd_up_mps2"]) for r in rows])
        vz = np.array([float(r["vz_up_mps"]) for r in rows])
        p = params["at_end_jerk50" if name.endswith("_jerk50") else "at_start"]
        out.append(Trace(name, t, a, vz, layouts[name], {k: float(v) for k, v in p.items()}))
    return out


def _vehicle(params: dict[str, float]) -> Vehicle:
    store = ParamStore()
    for k, v in params.items():
        if k in store:
            store.set(k, v)
    for k, v in {
        "SIM_ARM_DELAY": 0.0,
        "SIM_WIND_GUST": 0.0,
        "SIM_POS_NOISE": 0.0,
        "SIM_VEL_NOISE": 0.0,
        "FS_GCS_ENABLE": 0.0,
    }.items():
        store.set(k, v)
    return Vehicle(store, seed=0)


def _fly(v: Vehicle, seconds: float, dt: float, target: tuple[int, float] | None) -> list[float]:
    """Stream ``target`` (type_mask, up value) at 50 Hz for ``seconds``; vz after each step."""
    out = []
    n_ticks = round(seconds / TICK_S)
    sub = round(TICK_S / dt)
    for _ in range(n_ticks):
        if target is not None:
            mask, up = target
            vec = (0.0, 0.0, -up)
            zero = (0.0, 0.0, 0.0)
            if mask == ACCEL_ONLY:
                v.set_position_target(Frame.LOCAL_NED, mask, zero, zero, vec, 0.0, 0.0)
            else:
                v.set_position_target(Frame.LOCAL_NED, mask, zero, vec, zero, 0.0, 0.0)
        for _ in range(sub):
            v.step(dt)
            out.append(-v.state.vel_ned_m_s[2])
    return out


_SETTLED: dict[tuple[float, float], Vehicle] = {}


def hovering(base_alt_m: float, physics_hz: float = PHYSICS_HZ) -> Vehicle:
    """A fresh mock vehicle (default parameters, noise and gusts off) that took off in GUIDED
    to ``base_alt_m`` and hovered there; a copy of one cached per altitude and rate."""
    key = (base_alt_m, physics_hz)
    if key not in _SETTLED:
        dt = 1.0 / physics_hz
        v = _vehicle({})
        if v.set_mode(Mode.GUIDED) != Result.ACCEPTED or v.arm() != Result.ACCEPTED:
            raise RuntimeError("the mock refused GUIDED or arming")
        if v.takeoff(base_alt_m) != Result.ACCEPTED:
            raise RuntimeError("the mock refused the takeoff")
        _fly(v, base_alt_m / 1.5 + 10.0, dt, None)
        _SETTLED[key] = v
    return copy.deepcopy(_SETTLED[key])


def replay(trace: Trace, physics_hz: float = PHYSICS_HZ) -> tuple[np.ndarray, Vehicle]:
    """The mock's vertical speed [m/s, up] at the trace's row times, and the vehicle."""
    dt = 1.0 / physics_hz
    v = hovering(float(trace.layout["base_alt"]), physics_hz)  # type: ignore[arg-type]
    for name, val in trace.params.items():
        # the hover throttle is the mock's own, learned in its hover (the traced vehicle's
        # moved from 0.39 to 0.365 over the session; when each trace was flown is not known)
        if name in v.params and name != "MOT_THST_HOVER":
            v.params.set(name, val)
    t0 = trace.window()[0]
    drift = float(np.mean(trace.vz[trace.t_s < min(t0, 3.0) - 0.2]))
    _fly(v, 3.0, dt, (VEL_ONLY, drift))
    # the client's stream from t = 0
    t_end = float(trace.t_s[-1]) + TICK_S
    times: list[float] = []
    speeds: list[float] = []
    sub = round(TICK_S / dt)
    for k in range(math.ceil(t_end / TICK_S)):
        tk = k * TICK_S
        speeds += _fly(v, TICK_S, dt, trace.sent_at(tk))
        times += [tk + (j + 1) * dt for j in range(sub)]
    return np.interp(trace.t_s, np.array(times), np.array(speeds)), v


def acceleration(t: np.ndarray, vz: np.ndarray, half: int = 2) -> np.ndarray:
    """Central difference of vz over ±``half`` samples [m/s²] (nan at the ends)."""
    a = np.full_like(vz, np.nan)
    a[half:-half] = (vz[2 * half :] - vz[: -2 * half]) / (t[2 * half :] - t[: -2 * half])
    return a


def step_figures(trace: Trace, vz: np.ndarray) -> tuple[float, float]:
    """(time from the step's start to 63 % of the commanded acceleration [s], peak
    acceleration in the step's direction [m/s²]) of a step trace."""
    lay = trace.layout
    amp = float(lay["step_a_up"])  # type: ignore[arg-type]
    t0 = float(lay["excitation_start_s"])  # type: ignore[arg-type]
    hold = float(lay["step_hold_s"])  # type: ignore[arg-type]
    a = acceleration(trace.t_s, vz) * math.copysign(1.0, amp)
    w = (trace.t_s >= t0) & (trace.t_s <= t0 + hold + 0.1)
    tw, aw = trace.t_s[w], a[w]
    level = 0.63 * abs(amp)
    above = np.nonzero(aw >= level)[0]
    if len(above) == 0 or above[0] == 0:
        d63 = math.nan
    else:
        i = int(above[0])
        f = (level - aw[i - 1]) / (aw[i] - aw[i - 1])
        d63 = float(tw[i - 1] + f * (tw[i] - tw[i - 1]) - t0)
    return d63, float(np.nanmax(aw))


@dataclass(frozen=True)
class Fit:
    name: str
    rms_real: float
    rms_error: float
    d63_real: float = math.nan
    d63_mock: float = math.nan
    peak_real: float = math.nan
    peak_mock: float = math.nan

    @property
    def ratio(self) -> float:
        return self.rms_error / self.rms_real

    @property
    def is_step(self) -> bool:
        return not math.isnan(self.peak_real)


def fit(trace: Trace, physics_hz: float = PHYSICS_HZ) -> Fit:
    mock, _ = replay(trace, physics_hz)
    lo, hi = trace.window()
    w = (trace.t_s >= lo) & (trace.t_s <= hi)
    rms = float(np.sqrt(np.mean(trace.vz[w] ** 2)))
    err = float(np.sqrt(np.mean((mock[w] - trace.vz[w]) ** 2)))
    if not trace.is_step:
        return Fit(trace.name, rms, err)
    d_r, p_r = step_figures(trace, trace.vz)
    d_m, p_m = step_figures(trace, mock)
    return Fit(trace.name, rms, err, d_r, d_m, p_r, p_m)


def table(fits: Sequence[Fit]) -> str:
    """The fit as a Markdown table."""
    lines = [
        "| trace | vz RMS real [m/s] | RMS error [m/s] | ratio | 63 % delay real / mock [s] "
        "| peak accel real / mock [m/s²] |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for f in fits:
        step = (
            f"{f.d63_real:.3f} / {f.d63_mock:.3f} | {f.peak_real:.2f} / {f.peak_mock:.2f}"
            if f.is_step
            else "– | –"
        )
        lines.append(
            f"| {f.name} | {f.rms_real:.3f} | {f.rms_error:.4f} | {f.ratio:.3f} | {step} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------- the mock's own figures
def _mock_response(
    accel_of_t: object, seconds: float, physics_hz: float, params: dict[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(t, vz) of the mock hovering at 10 m under a streamed acceleration a(t)."""
    dt = 1.0 / physics_hz
    v = _vehicle(params or {})
    v.set_mode(Mode.GUIDED)
    v.arm()
    v.takeoff(10.0)
    _fly(v, 18.0, dt, None)
    _fly(v, 1.0, dt, (ACCEL_ONLY, 0.0))
    ts: list[float] = []
    vs: list[float] = []
    sub = round(TICK_S / dt)
    for k in range(round(seconds / TICK_S)):
        tk = k * TICK_S
        a = float(accel_of_t(tk))  # type: ignore[operator]
        vs += _fly(v, TICK_S, dt, (ACCEL_ONLY, a))
        ts += [tk + (j + 1) * dt for j in range(sub)]
    return np.array(ts), np.array(vs)


def ramp_fit(
    t: np.ndarray, vz: np.ndarray, t0: float, amp: float, hold: float
) -> tuple[float, float]:
    """The trace recorder's model, fitted by least squares: during a step of ``amp`` [m/s²]
    starting at ``t0`` and held ``hold`` s, the vertical speed is the integral of the command
    rate-limited at a jerk ``j`` after a dead time ``d``. Returns (d [s], j [m/s³])."""
    w = (t >= t0 - 0.1) & (t <= t0 + hold)
    tw, vw = t[w] - t0, vz[w]
    v0 = float(np.mean(vz[(t >= t0 - 0.3) & (t < t0)]))
    a = abs(amp)
    sign = math.copysign(1.0, amp)
    best = (math.inf, 0.0, 0.0)
    for d in np.arange(0.0, 0.2001, 0.0025):
        x = np.clip(tw - d, 0.0, None)
        for j in np.arange(1.0, 60.01, 0.25):
            tr = a / j  # ramp time
            ramp = 0.5 * j * np.minimum(x, tr) ** 2 + a * np.clip(x - tr, 0.0, None)
            e = float(np.sum((vw - v0 - sign * ramp) ** 2))
            if e < best[0]:
                best = (e, float(d), float(j))
    return best[1], best[2]


def step_response(
    amp: float, hold: float = 0.6, physics_hz: float = PHYSICS_HZ, jerk: float | None = None
) -> tuple[float, float, float]:
    """The mock (hovering at 10 m, default parameters, PSC_JERK_Z = ``jerk`` if given) under a
    step of ``amp`` m/s² held ``hold`` s: (ramp-fit dead time [s], ramp-fit jerk [m/s³],
    time to 63 % of the commanded acceleration [s])."""
    params = {} if jerk is None else {"PSC_JERK_Z": jerk}
    t, vz = _mock_response(
        lambda tk: amp if 0.5 <= tk < 0.5 + hold else 0.0, 2.0, physics_hz, params
    )
    d, j = ramp_fit(t, vz, 0.5, amp, hold)
    a = acceleration(t, vz, half=1) / amp
    i63 = int(np.argmax((t >= 0.5) & (a >= 0.63)))
    return d, j, float(t[i63] - 0.5)


def frequency_response(
    freqs_hz: Sequence[float], amp: float = 0.25, physics_hz: float = PHYSICS_HZ
) -> list[tuple[float, float, float]]:
    """(f [Hz], gain, phase [deg]) from commanded to achieved vertical acceleration for a
    small sine (below the jerk limit), by correlation over whole periods."""
    out = []
    for f in freqs_hz:
        periods = max(3, round(3.0 * f))
        settle = 1.0 / f
        total = settle + periods / f
        t, vz = _mock_response(
            lambda tk, f=f: amp * math.sin(2 * math.pi * f * tk), total, physics_hz
        )
        a = np.gradient(vz, t)
        w = t >= settle
        tt, aa = t[w], a[w]
        # the command goes out in 20 ms ticks like a client's: their hold (10 ms at the
        # fundamental) is part of what a client sees and is included
        ref = np.exp(-2j * math.pi * f * tt)
        c = 2.0 * np.mean(aa * ref) / amp  # complex response relative to sin(ωt) ↔ −j
        h = c * 1j
        out.append((f, float(abs(h)), math.degrees(float(np.angle(h)))))
    return out


def characterise(physics_hz: float = PHYSICS_HZ, traces: Sequence[Trace] = ()) -> str:
    """The mock's own figures at default parameters, and the same ramp fit on real steps."""
    v = _vehicle({})
    accel_max = v.derived.z_auto[2]
    lines = ["The mock's vertical response to acceleration targets (GUIDED, default parameters):"]
    j5 = jerk_used(v.zctl.gains, accel_max)
    j50 = jerk_used(replace(v.zctl.gains, jerk_max_m_s3=50.0), accel_max)
    lines.append(
        f"  shaping jerk: {j5:.2f} m/s³ (PSC_JERK_Z 5); with PSC_JERK_Z 50: {j50:.2f} m/s³ "
        f"(cap min(g, WPNAV_ACCEL_Z)·2π·PSC_ACCZ_FLTE/5)"
    )
    lines.append("  steps held 0.6 s: time to 63 % of the step, ramp fit (dead time, jerk):")
    for amp, jerk in ((0.5, None), (1.0, None), (2.0, None), (4.0, None), (0.5, 50.0), (1.0, 50.0)):
        d, j, t63 = step_response(amp, 0.6, physics_hz, jerk)
        tag = "" if jerk is None else " (PSC_JERK_Z 50)"
        lines.append(
            f"    {amp:g} m/s²{tag}: 63 % after {t63 * 1000:.0f} ms; "
            f"dead time {d * 1000:.0f} ms, jerk {j:.1f} m/s³"
        )
    steps = [t for t in traces if t.is_step and t.layout.get("step_hold_s") == 0.6]
    if steps:
        lines.append("  the ramp fit on the SITL steps held 0.6 s, real vs mock replay:")
        for tr in steps:
            lay = tr.layout
            t0 = float(lay["excitation_start_s"])  # type: ignore[arg-type]
            amp = float(lay["step_a_up"])  # type: ignore[arg-type]
            dr, jr = ramp_fit(tr.t_s, tr.vz, t0, amp, 0.6)
            dm, jm = ramp_fit(tr.t_s, replay(tr, physics_hz)[0], t0, amp, 0.6)
            lines.append(
                f"    {tr.name}: dead time {dr * 1000:.0f} / {dm * 1000:.0f} ms, "
                f"jerk {jr:.1f} / {jm:.1f} m/s³"
            )
    lines.append("  acceleration response to a 0.25 m/s² sine (gain, phase, equivalent delay):")
    for f, g, ph in frequency_response((0.1, 0.3, 0.5, 1.0, 2.0), physics_hz=physics_hz):
        lines.append(
            f"    {f:4.1f} Hz: gain {g:.2f}, phase {ph:6.1f}°, {-ph / 360.0 / f * 1000:5.0f} ms"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl_mock.fit", description=__doc__.split("\n")[0])
    ap.add_argument("--traces", type=Path, default=TRACE_DIR, help="trace directory")
    ap.add_argument("--physics-hz", type=float, default=PHYSICS_HZ)
    ap.add_argument("--only", nargs="*", help="trace names (default: all)")
    ap.add_argument("--characterise", action="store_true", help="the mock's own figures")
    ap.add_argument("--plot", type=Path, help="write a PNG of a few traces against the mock")
    args = ap.parse_args(argv)
    traces = [t for t in load_traces(args.traces) if not args.only or t.name in args.only]
    if args.characterise:
        print(characterise(args.physics_hz, traces))
        return 0
    if args.plot is not None:
        plot(traces, args.plot, args.physics_hz)
        return 0
    print(table([fit(t, args.physics_hz) for t in traces]))
    return 0


def plot(traces: Sequence[Trace], path: Path, physics_hz: float = PHYSICS_HZ) -> None:
    """A PNG of the vertical speed of some traces, real against mock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wanted = ["step_up1_0p6s", "step_dn4_0p6s", "step_up1_0p6s_jerk50", "guid_timeout"]
    chosen = [t for t in traces if t.name in wanted] or list(traces[:4])
    fig, axes = plt.subplots(len(chosen), 1, figsize=(8, 2.4 * len(chosen)), squeeze=False)
    for ax, tr in zip(axes[:, 0], chosen, strict=True):
        mock, _ = replay(tr, physics_hz)
        ax.plot(tr.t_s, tr.vz, label="ArduCopter SITL", lw=1.6)
        ax.plot(tr.t_s, mock, label="sitl_mock", lw=1.0, ls="--")
        ax.set_title(tr.name, fontsize=9)
        ax.set_ylabel("vz up [m/s]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
