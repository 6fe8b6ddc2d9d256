"""Parameter table of the simulated ArduCopter and its per-instance persistence.

Names, units and defaults follow ArduCopter V4.7.0-dev, the build the vertical-response traces
in ``tests/data/sitl-traces/`` were recorded from (cm, cm/s, centidegrees, seconds as ArduPilot
uses them; SITL's ``copter.parm`` defaults where SITL sets one, e.g. MOT_THST_HOVER 0.39); the
``SIM_*`` parameters are the mock's own physics and fault-injection knobs (documented in
``sitl_mock/README.md``).

Aliases (``PARAM_ALIASES``): names a client may know from another version, read and written
as the parameter they stand for, scaled to their own units; the parameter list (and the
state file) has the primary names only.

* 4.7 moved the MAVLink ids to ``MAV_SYSID`` / ``MAV_GCS_SYSID`` (ArduCopter/Parameters.cpp,
  "Move parameters into new MAV_ parameter namespace"): those are primary, ``SYSID_THISMAV`` /
  ``SYSID_MYGCS`` (4.6 and older) are aliases.
* The traced 4.7.0-dev still names the position controller ``PSC_POSZ_P``, ``PSC_VELZ_*``,
  ``PSC_ACCZ_*``, ``PSC_JERK_Z`` (AC_PosControl.cpp var_info; the vehicle reported these in
  ``params.json``) and the waypoint limits ``WPNAV_*``: those are primary. The 4.7 release
  renamed them (ArduPilot PRs #31513 and #33843) to ``PSC_D_POS_P``, ``PSC_D_VEL_*``,
  ``PSC_D_ACC_*`` (P, I, D ×0.1 and IMAX ×0.001: m/s² and throttle fractions instead of cm/s²
  and ‰), ``PSC_D_VEL_IMAX`` (×0.01, m/s²), ``PSC_D_JERK`` (``PSC_JERK_D`` in between),
  ``PSC_NE_POS_P`` / ``PSC_NE_VEL_P``, and ``WP_SPD``, ``WP_SPD_UP``, ``WP_SPD_DN``, ``WP_ACC``,
  ``WP_ACC_Z``, ``WP_RADIUS_M`` in m and m/s: those are aliases. PSC_ACCZ_FF and PSC_ACCZ_PDMX
  have no alias (their new scaling is not documented in those PRs).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used by ArduPilot."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


_INT_RANGE = {
    ParamType.INT8: (-128, 127),
    ParamType.INT16: (-32768, 32767),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}


@dataclass(frozen=True, slots=True)
class ParamDef:
    name: str
    default: float
    ptype: ParamType
    doc: str


def _p(name: str, default: float, ptype: ParamType, doc: str) -> ParamDef:
    return ParamDef(name, default, ptype, doc)


I8, I16, I32, F = ParamType.INT8, ParamType.INT16, ParamType.INT32, ParamType.REAL32

PARAM_DEFS: tuple[ParamDef, ...] = (
    _p("MAV_SYSID", 1, I16, "MAVLink system id of this vehicle (4.6: SYSID_THISMAV)"),
    _p("MAV_GCS_SYSID", 255, I16, "id of the GCS whose heartbeats keep FS_GCS quiet (SYSID_MYGCS)"),
    _p("FORMAT_VERSION", 120, I16, "eeprom format version (informational)"),
    _p("ARMING_CHECK", 1, I32, "1: run pre-arm checks; 0: skip them"),
    _p("DISARM_DELAY", 10, I8, "s; auto-disarm after this long landed and armed (0: never)"),
    _p("ANGLE_MAX", 3000, I16, "cdeg; maximum lean angle"),
    _p("GUID_TIMEOUT", 3.0, F, "s; velocity/accel/attitude targets expire after this"),
    _p("GUID_OPTIONS", 0, I32, "bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, not climb rate"),
    _p(
        "FS_GCS_ENABLE",
        0,
        I8,
        "GCS failsafe: 0 off, 1 RTL, 2 RTL, 3 SmartRTL->RTL, 4 SmartRTL->LAND, 5 LAND",
    ),
    _p("FS_GCS_TIMEOUT", 5.0, F, "s; GCS heartbeat loss before the failsafe triggers"),
    _p("FS_OPTIONS", 0, I32, "bit 3 (8): continue landing; bit 4 (16): continue in pilot modes"),
    _p("PILOT_SPEED_UP", 250, I16, "cm/s; maximum climb rate (pilot modes, attitude climb)"),
    _p("PILOT_SPEED_DN", 0, I16, "cm/s; maximum descent rate (0: use PILOT_SPEED_UP)"),
    _p("PILOT_ACCEL_Z", 250, I16, "cm/s/s; vertical acceleration in pilot modes"),
    _p("PILOT_TKOFF_ALT", 0, F, "cm; pilot takeoff altitude (informational)"),
    _p("WPNAV_SPEED", 1000, F, "cm/s; horizontal speed for position targets"),
    _p("WPNAV_SPEED_UP", 250, F, "cm/s; climb rate for position targets and takeoff"),
    _p("WPNAV_SPEED_DN", 150, F, "cm/s; descent rate for position targets"),
    _p("WPNAV_ACCEL", 250, F, "cm/s/s; horizontal acceleration limit"),
    _p("WPNAV_ACCEL_Z", 100, F, "cm/s/s; vertical acceleration limit"),
    _p("WPNAV_RADIUS", 200, F, "cm; waypoint radius"),
    _p("LAND_SPEED", 50, I16, "cm/s; final descent rate in LAND"),
    _p("LAND_SPEED_HIGH", 0, I16, "cm/s; descent rate above LAND_ALT_LOW (0: WPNAV_SPEED_DN)"),
    _p("LAND_ALT_LOW", 1000, I16, "cm; altitude where LAND slows to LAND_SPEED"),
    _p("RTL_ALT", 1500, I16, "cm; minimum altitude for the return leg of RTL"),
    _p("RTL_SPEED", 0, I16, "cm/s; horizontal RTL speed (0: WPNAV_SPEED)"),
    _p("RTL_ALT_FINAL", 0, I16, "cm; final RTL altitude (0: land)"),
    _p("PSC_POSZ_P", 1.0, F, "vertical position P gain [(m/s)/m]"),
    _p("PSC_VELZ_P", 5.0, F, "vertical velocity P gain [(cm/s/s)/(cm/s)]"),
    _p("PSC_VELZ_I", 0.0, F, "vertical velocity I gain"),
    _p("PSC_VELZ_D", 0.0, F, "vertical velocity D gain"),
    _p("PSC_VELZ_FF", 0.0, F, "vertical velocity feed-forward"),
    _p("PSC_VELZ_IMAX", 1000.0, F, "cm/s/s; vertical velocity integrator limit"),
    _p("PSC_VELZ_FLTE", 5.0, F, "Hz; vertical velocity error filter"),
    _p("PSC_VELZ_FLTD", 5.0, F, "Hz; vertical velocity D-term filter"),
    _p("PSC_ACCZ_P", 0.5, F, "vertical acceleration P gain [permille throttle per cm/s/s]"),
    _p("PSC_ACCZ_I", 1.0, F, "vertical acceleration I gain"),
    _p("PSC_ACCZ_D", 0.0, F, "vertical acceleration D gain"),
    _p("PSC_ACCZ_FF", 0.0, F, "vertical acceleration feed-forward"),
    _p("PSC_ACCZ_IMAX", 800.0, F, "permille; vertical acceleration integrator limit"),
    _p("PSC_ACCZ_FLTT", 0.0, F, "Hz; vertical acceleration target filter (0: off)"),
    _p("PSC_ACCZ_FLTE", 20.0, F, "Hz; vertical acceleration error filter"),
    _p("PSC_ACCZ_FLTD", 0.0, F, "Hz; vertical acceleration D-term filter (0: off)"),
    _p("PSC_ACCZ_PDMX", 0.0, F, "permille; limit of the P+D sum (0: off)"),
    _p("PSC_JERK_Z", 5.0, F, "m/s/s/s; vertical shaping jerk (capped by the ACCZ filters)"),
    _p("PSC_POSXY_P", 1.0, F, "horizontal position P gain"),
    _p("PSC_VELXY_P", 2.0, F, "horizontal velocity P gain"),
    _p("MOT_THST_HOVER", 0.39, F, "hover throttle 0..1 (learned with MOT_HOVER_LEARN)"),
    _p("MOT_HOVER_LEARN", 2, I8, "hover throttle learning: 0 off, 1 learn, 2 learn and save"),
    _p("MOT_THST_EXPO", 0.65, F, "thrust curve expo the autopilot linearises with"),
    _p("MOT_SPIN_MIN", 0.15, F, "motor output where thrust starts (0..1)"),
    _p("MOT_SPIN_MAX", 0.95, F, "motor output of full thrust (0..1)"),
    _p("MOT_SPIN_ARM", 0.10, F, "motor output when armed on the ground (0..1)"),
    _p("INS_ACCEL_FILTER", 20, I16, "Hz; accelerometer low-pass (2nd order)"),
    _p("FLTMODE1", 0, I8, "flight mode for switch position 1"),
    _p("SERIAL0_PROTOCOL", 2, I8, "2: MAVLink2"),
    _p("SERIAL0_BAUD", 115, I32, "console baud / 1000 (informational)"),
    _p("BATT_CAPACITY", 3300, I32, "mAh"),
    # --- the mock's own physics parameters ---
    _p("SIM_ARM_DELAY", 5.0, F, "s; pre-arm 'EKF ready' delay after boot"),
    _p("SIM_MASS_KG", 0.08, F, "kg; nominal airframe mass (paper: 0.08)"),
    _p("SIM_MASS_PCT", 0.0, F, "%; payload change: true mass = SIM_MASS_KG*(1+pct/100)"),
    _p("SIM_KF", 3.1e-8, F, "N/(rad/s)^2; rotor thrust coefficient (paper: 3.1e-8)"),
    _p("SIM_RPM_MAX", 39760.0, F, "rpm; rotor speed at full thrust (4*kf*w^2 = 2.74 m g)"),
    _p("SIM_ACT_TAU", 0.02, F, "s; first-order thrust (actuator) lag"),
    _p("SIM_ATT_TAU", 0.08, F, "s; first-order attitude lag"),
    _p("SIM_DRAG_LIN", 0.02, F, "N/(m/s); linear drag"),
    _p("SIM_DRAG_QUAD", 0.005, F, "N/(m/s)^2; quadratic drag"),
    _p("SIM_WIND_SPD", 0.0, F, "m/s; steady horizontal wind speed"),
    _p("SIM_WIND_DIR", 0.0, F, "deg; direction the steady wind blows from"),
    # calm by default, as ArduCopter SITL's defaults (SIM_WIND_SPD = SIM_WIND_TURB = 0)
    _p("SIM_WIND_GUST", 0.0, F, "m/s; gust bound W: |gust| < W always (paper Assumption 1)"),
    _p("SIM_WIND_TC", 2.0, F, "s; gust correlation time"),
    # real ArduCopter SITL in a settled hover (tests/data/sitl-traces/noise_floor.csv, 1 s
    # high-pass): altitude 0.08 mm, climb rate 0.13 mm/s; a real airframe is noisier: raise both
    _p("SIM_POS_NOISE", 0.0001, F, "m; std dev of reported position noise"),
    _p("SIM_VEL_NOISE", 0.0002, F, "m/s; std dev of reported velocity noise"),
    _p("SIM_BIAS_Z", 0.0, F, "m; bias added to reported altitude (up-positive)"),
    # --- fault injection ---
    _p("SIM_LOSS_PCT", 0.0, F, "%; packet loss, each direction"),
    _p("SIM_LAT_MS", 0.0, F, "ms; added latency on outgoing messages"),
    _p("SIM_JIT_MS", 0.0, F, "ms; extra uniform random latency 0..J on outgoing (order kept)"),
    _p("SIM_LINK_DROP_S", 0.0, F, "s; writing T>0 drops all traffic for T s, then resets to 0"),
    _p("SIM_HB_DROP_S", 0.0, F, "s; writing T>0 drops the periodic HEARTBEAT (only) for T s"),
    _p("SIM_TELEM_FRZ", 0, I8, "1: telemetry values frozen at their current values"),
)

PARAM_INDEX: dict[str, int] = {d.name: i for i, d in enumerate(PARAM_DEFS)}
PARAM_BY_NAME: dict[str, ParamDef] = {d.name: d for d in PARAM_DEFS}


@dataclass(frozen=True, slots=True)
class ParamAlias:
    """Another name for ``primary``: its value is the primary's times ``scale``."""

    name: str
    primary: str
    scale: float = 1.0


def _aliases() -> tuple[ParamAlias, ...]:
    a = [
        ParamAlias("SYSID_THISMAV", "MAV_SYSID"),
        ParamAlias("SYSID_MYGCS", "MAV_GCS_SYSID"),
        ParamAlias("PSC_D_POS_P", "PSC_POSZ_P"),
        ParamAlias("PSC_D_JERK", "PSC_JERK_Z"),
        ParamAlias("PSC_JERK_D", "PSC_JERK_Z"),
        ParamAlias("PSC_NE_POS_P", "PSC_POSXY_P"),
        ParamAlias("PSC_NE_VEL_P", "PSC_VELXY_P"),
        ParamAlias("PSC_D_VEL_IMAX", "PSC_VELZ_IMAX", 0.01),
        ParamAlias("PSC_D_ACC_IMAX", "PSC_ACCZ_IMAX", 0.001),
        ParamAlias("WP_SPD", "WPNAV_SPEED", 0.01),
        ParamAlias("WP_SPD_UP", "WPNAV_SPEED_UP", 0.01),
        ParamAlias("WP_SPD_DN", "WPNAV_SPEED_DN", 0.01),
        ParamAlias("WP_ACC", "WPNAV_ACCEL", 0.01),
        ParamAlias("WP_ACC_Z", "WPNAV_ACCEL_Z", 0.01),
        ParamAlias("WP_RADIUS_M", "WPNAV_RADIUS", 0.01),
    ]
    a += [
        ParamAlias(f"PSC_D_VEL_{s}", f"PSC_VELZ_{s}") for s in ("P", "I", "D", "FF", "FLTE", "FLTD")
    ]
    a += [ParamAlias(f"PSC_D_ACC_{s}", f"PSC_ACCZ_{s}", 0.1) for s in ("P", "I", "D")]
    a += [ParamAlias(f"PSC_D_ACC_{s}", f"PSC_ACCZ_{s}") for s in ("FLTT", "FLTE", "FLTD")]
    return tuple(a)


PARAM_ALIASES: dict[str, ParamAlias] = {a.name: a for a in _aliases()}


def canonical_name(name: str) -> str:
    """The primary name for ``name`` (itself when it is one); unknown names pass through."""
    alias = PARAM_ALIASES.get(name)
    return alias.primary if alias is not None else name


def param_known(name: str) -> bool:
    """A primary parameter name or an alias."""
    return name in PARAM_BY_NAME or name in PARAM_ALIASES


class ParamError(ValueError):
    """A parameter name or value that cannot be used."""


def coerce(d: ParamDef, value: float) -> float:
    """Value as stored for this parameter's type: integers rounded and clamped to range."""
    if not math.isfinite(value):
        raise ParamError(f"{d.name}: value must be finite, got {value}")
    if d.ptype == ParamType.REAL32:
        return float(value)
    lo, hi = _INT_RANGE[d.ptype]
    return float(min(max(round(value), lo), hi))


class ParamStore:
    """Values of one vehicle's parameters; persisted as JSON when a path is given.

    The file holds only values that differ from the defaults (like ArduPilot's eeprom), so a
    new default reaches old state directories.
    """

    def __init__(self, defaults: dict[str, float] | None = None, path: Path | None = None) -> None:
        self.path = path
        self._defaults = {d.name: d.default for d in PARAM_DEFS}
        for k, v in (defaults or {}).items():
            d, scale = self._resolve(k)
            self._defaults[d.name] = coerce(d, v / scale)
        self._values = dict(self._defaults)
        self._volatile: dict[str, float] = {}
        """Values changed by the vehicle itself that are not to be saved (``set_volatile``)."""
        self.version = 0
        """Incremented on every change, so users can cache derived values."""
        self.dirty = False
        self.save_errors = 0
        """Saves that failed (full or read-only disk); the values stay dirty and in memory."""

    @staticmethod
    def _def(name: str) -> ParamDef:
        try:
            return PARAM_BY_NAME[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    @staticmethod
    def _resolve(name: str) -> tuple[ParamDef, float]:
        """Definition of the primary parameter and the alias's scale (1 for a primary)."""
        alias = PARAM_ALIASES.get(name)
        if alias is not None:
            return PARAM_BY_NAME[alias.primary], alias.scale
        return ParamStore._def(name), 1.0

    def __len__(self) -> int:
        return len(PARAM_DEFS)

    def __iter__(self) -> Iterator[tuple[int, ParamDef, float]]:
        for i, d in enumerate(PARAM_DEFS):
            yield i, d, self._volatile.get(d.name, self._values[d.name])

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and param_known(name)

    def get(self, name: str) -> float:
        """Value of a parameter, or of an alias in the alias's units."""
        d, scale = self._resolve(name)
        return self._volatile.get(d.name, self._values[d.name]) * scale

    def set(self, name: str, value: float) -> float:
        """Set and return the stored value (in the units of ``name``, which may be an alias);
        raises ParamError for unknown names or NaN/inf."""
        d, scale = self._resolve(name)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        v = coerce(d, value / scale)
        live = self._volatile.pop(d.name, None)
        if self._values[d.name] != v or (live is not None and live != v):
            self.version += 1
        if self._values[d.name] != v:
            self._values[d.name] = v
            self.dirty = True
        return v * scale

    def set_volatile(self, name: str, value: float) -> None:
        """A value the vehicle changed by itself (a learned MOT_THST_HOVER): read back by
        ``get`` and PARAM_REQUEST_*, but not saved, like an AP_Param ``set`` without ``save``.
        A later ``set`` of the parameter replaces it."""
        d, scale = self._resolve(name)
        v = coerce(d, value / scale)
        if self._volatile.get(d.name, self._values[d.name]) != v:
            self._volatile[d.name] = v
            self.version += 1

    def load(self) -> None:
        """Read saved values; a missing file is a fresh vehicle, a corrupt one is an error."""
        if self.path is None or not self.path.exists():
            return
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise ParamError(f"cannot read parameter file {self.path}: {e}") from e
        if not isinstance(data, dict) or not isinstance(data.get("params"), dict):
            raise ParamError(f"parameter file {self.path} has no 'params' table")
        for k, v in data["params"].items():
            if param_known(k) and isinstance(v, int | float) and math.isfinite(v):
                # older state files may use an alias (SYSID_THISMAV before 4.7)
                d, scale = self._resolve(k)
                self._values[d.name] = coerce(d, float(v) / scale)
        self._volatile.clear()
        self.version += 1

    def save(self) -> bool:
        """Atomically write values that differ from the defaults (temp file, fsync, replace).

        A failure (``ENOSPC``, ``EROFS``) is counted in ``save_errors`` and leaves the previous
        file in place and the store dirty, so the next periodic save tries again: a full disk
        never stops the simulated vehicles.  (The buffered file write continues short writes
        itself and raises on a failing one; the rename happens only after the fsync.)
        Returns whether the values are on disk.
        """
        if self.path is None:
            self.dirty = False
            return True
        changed = {k: v for k, v in self._values.items() if v != self._defaults[k]}
        payload = json.dumps({"format": 1, "params": changed}, indent=1, sort_keys=True)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".params.", dir=self.path.parent)
        except OSError:
            self.save_errors += 1
            return False
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(payload)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError:
            Path(tmp).unlink(missing_ok=True)
            self.save_errors += 1
            return False
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        self.dirty = False
        return True
