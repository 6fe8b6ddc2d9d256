"""What the autopilot enforces on a vertical acceleration target, read from its parameters.

The agent reads these at start-up and keeps its command inside them (``agent/envelope.py``).
Parameter names and units are the flight stack's; the values here are SI.

ArduCopter (4.x, checked in 4.7.0-dev sources):

* ``GUIDED`` hands an acceleration target to ``AC_PosControl::input_accel_U_m``, which shapes
  it with ``shape_accel`` at the jerk ``_jerk_max_u_msss``.  ``set_max_speed_accel_U_m``
  derives that jerk as ``PSC_JERK_Z`` bounded by the acceleration PID's filters:
  ``min(PSC_JERK_Z, min(g, a_max) · 2π · f / 5)`` for ``f`` = ``PSC_ACCZ_FLTT`` and
  ``PSC_ACCZ_FLTE`` where positive, with ``a_max`` = ``WPNAV_ACCEL_Z`` (GUIDED sets the
  position controller's limits from the waypoint navigator's).  Measured on real SITL:
  ``PSC_JERK_Z`` = 50 flew at ~25 m/s³ = 1 m/s² · 2π · 20 Hz / 5.
* No acceleration bound applies to the shaped target itself (steps of 4.4 m/s² were flown
  unsaturated); the thrust does: full throttle gives about ``g (1 / MOT_THST_HOVER − 1)``
  upwards.  Climb and descent rates for GUIDED position/velocity targets are
  ``WPNAV_SPEED_UP`` / ``WPNAV_SPEED_DN`` (cm/s); the agent keeps to them too.
* ``GUID_TIMEOUT`` (s): how long the last acceleration target is flown without a new one.
* Fence: ``FENCE_ENABLE``, ``FENCE_TYPE`` bit 0 = maximum altitude ``FENCE_ALT_MAX`` (m).
* GCS failsafe: ``FS_GCS_ENABLE``; only HEARTBEATs whose *system* id is ``MAV_GCS_SYSID``
  (4.7; before: ``SYSID_MYGCS``) count (``GCS_MAVLINK::handle_heartbeat``).

PX4 (multicopter position control): ``MPC_ACC_UP_MAX``, ``MPC_ACC_DOWN_MAX`` (m/s²),
``MPC_Z_VEL_MAX_UP`` / ``MPC_Z_VEL_MAX_DN`` (m/s), ``COM_OF_LOSS_T`` (s).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

GRAVITY_MPS2 = 9.80665

ARDUCOPTER_PARAMS = (
    "PSC_JERK_Z", "PSC_ACCZ_FLTT", "PSC_ACCZ_FLTE", "WPNAV_ACCEL_Z", "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN", "MOT_THST_HOVER", "GUID_TIMEOUT", "FENCE_ENABLE", "FENCE_TYPE",
    "FENCE_ALT_MAX", "FS_GCS_ENABLE",
)
"""Parameters read from an ArduCopter (``MAV_GCS_SYSID`` is read by either of its names)."""
GCS_SYSID_NAMES = ("MAV_GCS_SYSID", "SYSID_MYGCS")
"""ArduPilot 4.7 renamed ``SYSID_MYGCS`` to ``MAV_GCS_SYSID`` (and ``SYSID_THISMAV`` to
``MAV_SYSID``): the new name first, the old one where it is not known."""
PX4_PARAMS = ("MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
              "COM_OF_LOSS_T")


@dataclass(frozen=True)
class AutopilotLimits:
    """The vertical limits an autopilot enforces (None / inf: it enforces none)."""

    jerk_mps3: float = math.inf
    accel_up_mps2: float = math.inf
    accel_down_mps2: float = math.inf
    climb_max_mps: float = math.inf
    descent_max_mps: float = math.inf
    setpoint_timeout_s: float | None = None
    fence_alt_max_m: float | None = None
    """The autopilot's own altitude fence, when enabled."""
    gcs_failsafe: bool = False
    gcs_sysid: int | None = None
    source: str = "autopilot"
    """``autopilot`` (read), ``partly read`` or ``fallback`` (nothing could be read)."""
    missing: tuple[str, ...] = ()


CONSERVATIVE = AutopilotLimits(jerk_mps3=5.0, accel_up_mps2=2.5, accel_down_mps2=2.5,
                               climb_max_mps=1.5, descent_max_mps=1.0, source="fallback")
"""Used when the autopilot's parameters cannot be read: ArduCopter's default jerk
(``PSC_JERK_Z`` = 5 m/s³), ±2.5 m/s² (PILOT_ACCEL_Z), and climb/descent rates below both
stacks' defaults."""


def _num(p: Mapping[str, float | None], name: str) -> float | None:
    """The finite value read for ``name``, else None."""
    v = p.get(name)
    return float(v) if v is not None and math.isfinite(v) else None


def _positive(p: Mapping[str, float | None], name: str, scale: float = 1.0) -> float:
    v = _num(p, name)
    return v * scale if v is not None and v > 0 else math.inf


def arducopter_limits(p: Mapping[str, float | None]) -> AutopilotLimits:
    """Derive the limits from ArduCopter parameter values (None: not read)."""
    missing = tuple(n for n in (*ARDUCOPTER_PARAMS, "MAV_GCS_SYSID") if _num(p, n) is None)
    if _num(p, "PSC_JERK_Z") is None and _num(p, "WPNAV_ACCEL_Z") is None:
        return AutopilotLimits(**{**CONSERVATIVE.__dict__, "missing": missing})
    jerk = _positive(p, "PSC_JERK_Z")
    if not math.isfinite(jerk):
        jerk = CONSERVATIVE.jerk_mps3
    a_max = _positive(p, "WPNAV_ACCEL_Z", 0.01)
    if not math.isfinite(a_max):
        a_max = CONSERVATIVE.accel_up_mps2
    for f in ("PSC_ACCZ_FLTT", "PSC_ACCZ_FLTE"):
        hz = _num(p, f)
        if hz is not None and hz > 0:
            jerk = min(jerk, min(GRAVITY_MPS2, a_max) * 2.0 * math.pi * hz / 5.0)
    hover = _num(p, "MOT_THST_HOVER")
    a_up = (GRAVITY_MPS2 * (1.0 / hover - 1.0) if hover is not None and 0.05 < hover < 0.95
            else math.inf)
    fence = None
    fe, ft, fa = _num(p, "FENCE_ENABLE"), _num(p, "FENCE_TYPE"), _num(p, "FENCE_ALT_MAX")
    if fe and ft is not None and int(ft) & 1 and fa is not None:
        fence = fa
    gcs = _num(p, "MAV_GCS_SYSID")
    return AutopilotLimits(
        jerk_mps3=jerk, accel_up_mps2=a_up, accel_down_mps2=GRAVITY_MPS2,
        climb_max_mps=_positive(p, "WPNAV_SPEED_UP", 0.01),
        descent_max_mps=_positive(p, "WPNAV_SPEED_DN", 0.01),
        setpoint_timeout_s=_num(p, "GUID_TIMEOUT"), fence_alt_max_m=fence,
        gcs_failsafe=bool(_num(p, "FS_GCS_ENABLE")),
        gcs_sysid=int(gcs) if gcs is not None else None,
        source="autopilot" if not missing else "partly read", missing=missing)


def px4_limits(p: Mapping[str, float | None]) -> AutopilotLimits:
    """Derive the limits from PX4 parameter values (None: not read)."""
    missing = tuple(n for n in PX4_PARAMS if _num(p, n) is None)
    if len(missing) == len(PX4_PARAMS):
        return AutopilotLimits(**{**CONSERVATIVE.__dict__, "missing": missing})
    return AutopilotLimits(
        accel_up_mps2=_positive(p, "MPC_ACC_UP_MAX"),
        accel_down_mps2=_positive(p, "MPC_ACC_DOWN_MAX"),
        climb_max_mps=_positive(p, "MPC_Z_VEL_MAX_UP"),
        descent_max_mps=_positive(p, "MPC_Z_VEL_MAX_DN"),
        setpoint_timeout_s=_num(p, "COM_OF_LOSS_T"),
        source="autopilot" if not missing else "partly read", missing=missing)


def read_limits(read: Callable[[str], float | None], is_px4: bool) -> AutopilotLimits:
    """Read the parameters with ``read(name)`` (e.g. ``VehicleLink.read_param``) and derive
    the limits; stops asking after two unanswered names in a row at the start (an autopilot
    that answers no parameter request costs seconds, not a minute)."""
    names = PX4_PARAMS if is_px4 else ARDUCOPTER_PARAMS
    values: dict[str, float | None] = {}
    for i, n in enumerate(names):
        values[n] = read(n)
        if i == 1 and values[names[0]] is None and values[n] is None:
            break
    if not is_px4 and any(v is not None for v in values.values()):
        for n in GCS_SYSID_NAMES:
            v = read(n)
            if v is not None:
                values["MAV_GCS_SYSID"] = v
                break
    return px4_limits(values) if is_px4 else arducopter_limits(values)
