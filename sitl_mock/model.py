"""What the mock's vertical channel looks like to a controller above it, as a model that
controller can use: the first-order lag that best fits the mock's response.

ArduCopter's GUIDED acceleration path (``sitl_mock.vertical``: jerk-limited shaping, the
position/velocity/acceleration loops, the throttle path) answers a small acceleration command
much like a first-order lag of ~0.1 s.  :func:`vertical_model` measures it the way an agent
does in flight: the mock hovers (noise and gusts off), a chirp of commanded accelerations is
streamed into it at the agent's period, and :class:`swarm_service.control.lag_id.LagIdentifier`
fits ``dā/dt = (a − ā)/τ``, ``dV/dt = β ā + d`` to the commands and the true climb rate.

``swarm report`` asks for it through the command line (``python -m sitl_mock.model --json``),
so the service never imports the mock::

    {"tau_s": 0.1, "input_gain": 0.98, "disturbance_mps2": 0.0, "residual_rms_mps": ...,
     "period_s": 0.05, "params": {}}
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from typing import Any

CHIRP_S = 20.0
CHIRP_HZ = (0.1, 2.0)
"""Chirp duration [s] and its start and end frequencies [Hz] (the band a 20 Hz altitude loop
acts in)."""
CHIRP_AMPLITUDE_MPS2 = 0.5
"""Small signal: well inside WPNAV_ACCEL_Z, where the jerk limit shapes but rarely saturates."""


def chirp(t_s: float) -> float:
    """The commanded acceleration at ``t_s`` [m/s², up]: a linear chirp."""
    f0, f1 = CHIRP_HZ
    phase = 2.0 * math.pi * (f0 * t_s + 0.5 * (f1 - f0) / CHIRP_S * t_s * t_s)
    return CHIRP_AMPLITUDE_MPS2 * math.sin(phase)


def vertical_model(params: Mapping[str, float] | None = None,
                   period_s: float = 0.05) -> dict[str, Any]:
    """The best-fitting first-order lag of the mock with ``params`` (its defaults otherwise),
    identified from a chirp streamed every ``period_s`` (see the module docstring)."""
    from sitl_mock.fit import PHYSICS_HZ, _mock_response
    from swarm_service.control.lag_id import LagIdentifier

    _, vz = _mock_response(chirp, CHIRP_S, PHYSICS_HZ, dict(params or {}))
    ident = LagIdentifier(period_s)
    k = 0
    while k * period_s < CHIRP_S:
        tk = k * period_s
        # the climb rate measured at the tick (the last physics step at or before it)
        i = max(0, math.floor(tk * PHYSICS_HZ + 1e-9) - 1)
        ident.feed(chirp(tk), float(vz[i]) if k else 0.0)
        k += 1
    est = ident.estimate()
    if est is None:
        raise RuntimeError("the chirp did not excite the mock enough to fit a lag")
    return {"tau_s": est.tau_s, "input_gain": est.input_gain,
            "disturbance_mps2": est.disturbance_mps2,
            "residual_rms_mps": est.residual_rms_mps, "period_s": period_s,
            "params": dict(params or {})}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_mock.model",
                                description="The first-order lag that best fits the mock's "
                                            "vertical response (a chirp, LagIdentifier).")
    p.add_argument("--param", action="append", default=[], metavar="NAME=V",
                   help="a mock parameter (repeatable), e.g. SIM_MASS_PCT=-30")
    p.add_argument("--period-s", type=float, default=0.05, help="the agent's period")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = p.parse_args(argv)
    from sitl_mock.cli import parse_param

    params: dict[str, float] = {}
    for spec in args.param:
        try:
            _, name, value = parse_param(spec)
        except argparse.ArgumentTypeError as e:
            p.error(str(e))
        params[name] = value
    m = vertical_model(params, args.period_s)
    print(json.dumps(m) if args.json else
          f"tau {m['tau_s']:g} s, input gain {m['input_gain']:.3f}, disturbance "
          f"{m['disturbance_mps2']:+.3f} m/s² (residual {m['residual_rms_mps']:.2g} m/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
