"""The one swarm configuration parser: a versioned TOML file read into frozen dataclasses.

Every unknown key and every bad value is a :class:`~swarm_service.errors.ConfigError` that
names it (``agents[1].sysid: expected an integer in 1..255, found 'x'``).  Required fields
have no default; units are in the field names.  ``deploy/swarm.toml`` is the commented
reference.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import MISSING, Field, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, TypeVar, cast, get_args

from swarm_service.agent.learners import KINDS
from swarm_service.errors import ConfigError

CONFIG_VERSION = 1
Role = Literal["leader", "follower"]
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_BARE_KEY_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_MAX_SHOWN = 80
_T = TypeVar("_T")


def _key(key: object) -> str:
    """A key as TOML spells it: bare when it can be, else quoted (one line, bounded)."""
    text = str(key)
    if _BARE_KEY_RE.match(text) and len(text) <= _MAX_SHOWN:
        return text
    quoted = json.dumps(text, ensure_ascii=False)
    return quoted if len(quoted) <= _MAX_SHOWN else quoted[: _MAX_SHOWN - 3] + "..."


def _show(v: object) -> str:
    """``repr(v)`` for an error message: one line and at most ~80 characters, also for
    values Python refuses to print whole (integers of more than 4300 digits)."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**30:
        return f"an integer of {len(str(abs(v))) if abs(v) < 10**4000 else 'over 4000'} digits"
    try:
        text = repr(v)
    except ValueError:  # e.g. a list holding an integer too long to print
        text = f"a {type(v).__name__} that cannot be shown"
    return text if len(text) <= _MAX_SHOWN else text[: _MAX_SHOWN - 3] + "..."


def _meta(kind: str, *, lo: float | None = None, hi: float | None = None,
          lo_open: bool = False, choices: tuple[str, ...] = (),
          table: str | None = None) -> dict[str, Any]:
    """What :func:`parse` needs to read a field: its TOML kind and bounds (``lo_open``: the
    lower bound is excluded; ``choices``: the allowed strings), written once on the field.
    :func:`with_overrides` checks command-line values against the same ones.  ``table``: the
    TOML table of a top-level :class:`SwarmConfig` field (``swarm``, ``weights``).  A required
    key is ``field(metadata=_meta(...))``: no default."""
    return {"kind": kind, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices,
            "table": table}


def _spec(kind: str, default: Any, **bounds: Any) -> Any:
    """A config field with a default (see :func:`_meta`)."""
    return field(default=default, metadata=_meta(kind, **bounds))


_SECTION = {"section": True}
"""Metadata of a :class:`SwarmConfig` field that is a TOML table read into its own frozen
dataclass (every field of which has a default)."""


@dataclass(frozen=True)
class AgentConfig:
    """One drone."""

    id: str = field(metadata=_meta("name"))
    role: Role = field(metadata=_meta("str", choices=get_args(Role)))
    mavlink: str = field(metadata=_meta("str"))
    """pymavlink-style connection string: ``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550``…"""
    sysid: int = field(metadata=_meta("int", lo=1, hi=255))
    """Expected SYSID of the autopilot; the agent talks as (sysid, component 191)."""
    offset_m: float = _spec("float", 0.0, lo=-1000.0, hi=1000.0)
    """Formation offset: altitude above (+) or below (-) the leader [m]."""
    neighbours: tuple[str, ...] = _spec("str_list", ())
    """Static topology: agents this one listens to (followers only)."""
    zenoh_listen: tuple[str, ...] = _spec("str_list", ())
    zenoh_connect: tuple[str, ...] = _spec("str_list", ())
    hold_north_m: float | None = _spec("float", None, lo=-1e6, hi=1e6)
    """Horizontal hold point (local NED north); default: where the drone is at take-off."""
    hold_east_m: float | None = _spec("float", None, lo=-1e6, hi=1e6)
    signing_key_file: str | None = _spec("str", None)
    """MAVLink 2 signing key of this vehicle (overrides ``[mavlink] signing_key_file``)."""


@dataclass(frozen=True)
class Phase:
    """One graph of a switching schedule: who listens to whom, for ``dwell_s``."""

    dwell_s: float = field(metadata=_meta("float", lo=0.01, hi=3600.0))
    edges: tuple[tuple[str, str], ...] = ()
    """(listener, talker) pairs."""


@dataclass(frozen=True)
class TopologyConfig:
    kind: Literal["static", "switching"] = _spec("str", "static",
                                                 choices=("static", "switching"))
    preset: Literal["paper", "custom"] = _spec("str", "custom", choices=("paper", "custom"))
    phases: tuple[Phase, ...] = ()
    observer_gain: float = _spec("float", 5.0, lo=0.0, hi=1000.0, lo_open=True)
    """Weight ``a_ij`` of every edge in eq. (9) [1/s] (the paper's Laplacians use 1)."""
    dwell_s: float = _spec("float", 0.5, lo=0.01, hi=3600.0)
    """Dwell of each graph of the ``paper`` preset [s]."""


@dataclass(frozen=True)
class LeaderProfile:
    """The A→B→A reference ``h*(t) = (low+high)/2 - (high-low)/2 cos(2π t/period)``."""

    low_m: float = _spec("float", 2.0, lo=0.2, hi=1000.0)
    high_m: float = _spec("float", 3.0, lo=0.2, hi=1000.0)
    period_s: float = _spec("float", 30.0, lo=1.0, hi=3600.0)
    kp_per_s2: float = _spec("float", 4.0, lo=0.0, hi=100.0, lo_open=True)
    kv_per_s: float = _spec("float", 3.0, lo=0.0, hi=100.0, lo_open=True)


@dataclass(frozen=True)
class LearnerConfig:
    kind: str = _spec("str", KINDS[0], choices=KINDS)
    """A row of :data:`swarm_service.agent.learners.LEARNERS`."""
    mu: float = _spec("float", 0.998, lo=0.0, hi=1.0, lo_open=True)
    warmup_samples: int = _spec("int", 100, lo=1, hi=100000)
    min_samples_per_policy: int = _spec("int", 40, lo=1, hi=100000)
    window_samples: int = _spec("int", 1000, lo=16, hi=100000)
    """Not used by ``rls`` any more (its critic keeps its whole history, weighted by ``mu``);
    still accepted so that older configs load."""
    deadline_s: float | None = _spec("float", None, lo=0.0, hi=10.0, lo_open=True)
    """Budget of one learner step [s]; default half the control period."""
    exploration_u: float = _spec("float", 0.2, lo=0.0, hi=1.0)
    """Exploration amplitude added to u (units of u; a_z = b u) while learning."""
    qr_batch_s: float = _spec("float", 5.0, lo=0.5, hi=600.0)
    """qr-solver: data window before its one batch update [s]."""
    inject_delay_ms: float = _spec("float", 0.0, lo=0.0, hi=60000.0)
    """Test-only: delay every learner step by this much (shows the deadline fallback)."""
    max_consecutive_rejections: int = _spec("int", 60, lo=1, hi=100000)
    trust_region: float = _spec("float", 25.0, lo=0.0, hi=1e6, lo_open=True)
    reference_radius: float = _spec("float", 0.5, lo=0.0, hi=1e6, lo_open=True)
    """Candidates farther than this (relative) from the nominal Riccati gain are rejected."""
    linear_features: bool = _spec("bool", True)
    """Give the LSTD-Q critic linear features too (unbiased under constant disturbances)."""
    exogenous: bool = _spec("bool", True)
    """Give the LSTD-Q critic the formation point's climb rate as an extra state (drag and
    other real-vehicle terms act on it; without it the critic is biased by them)."""
    relearn_after_s: float = _spec("float", 10.0, lo=0.0, hi=86400.0)
    """After a freeze, restart with a fresh critic this much later (0: never)."""
    max_relearns: int = _spec("int", 3, lo=0, hi=1000)
    """Restarts allowed without an accepted update in between; then the freeze stays."""
    p_trust_region: float = _spec("float", 10.0, lo=0.0, hi=1e9, lo_open=True)
    """A candidate whose P is farther than this (relative, Frobenius) from the model's
    Riccati P is rejected; ``p_diverged_after`` of them in a row freeze learning."""
    p_diverged_after: int = _spec("int", 3, lo=1, hi=1000)
    restart_after_rejections: int = _spec("int", 10, lo=0, hi=100000)
    """A critic that proposed this many rejected candidates in a row is replaced by a fresh
    one (the gain in use flies on; counts as a restart, at most ``max_relearns`` without an
    accepted update; 0: never)."""
    plant_change_mps2: float = _spec("float", 0.3, lo=0.0, hi=100.0)
    """A step of the filter's disturbance estimate this large means the vehicle changed
    (a payload): learning freezes, the vehicle is identified anew, the critic restarts
    centred on the new operating point (0: off)."""
    plant_change_settle_s: float = _spec("float", 5.0, lo=0.5, hi=600.0)
    """Shortest identification window after a change (at most twice this)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """The vertical Kalman filter and the actuator model the learner assumes."""

    actuator_lag_s: float | None = _spec("float", None, lo=0.0, hi=2.0)
    """First-order lag of the autopilot's acceleration response [s].  Unset (the default):
    identified in flight from the first ``identify_s`` of exploration data, starting from
    ``INITIAL_LAG_S``; a number: that lag, not identified (0 = none, no filter)."""
    identify_s: float = _spec("float", 8.0, lo=1.0, hi=600.0)
    """Seconds of regular flight the lag is identified over before learning starts."""
    sensor_noise_p_m: float = _spec("float", 0.005, lo=1e-5, hi=10.0)
    sensor_noise_v_mps: float = _spec("float", 0.01, lo=1e-5, hi=10.0)
    process_noise_v: float = _spec("float", 1e-5, lo=1e-9, hi=100.0)
    """Variance per step the filter allows the climb rate beyond its model [(m/s)²].  Lower
    filters more (the critic's gain error fell from 0.25 to 0.06-0.11 going from 1e-4 to
    1e-5, offline) and leans more on the model, hence the disturbance state."""
    disturbance_noise: float = _spec("float", 1e-5, lo=0.0, hi=100.0)
    """Variance per step of the acceleration-disturbance state [(m/s²)²]; 0: no such state
    (and no payload-change detection)."""


@dataclass(frozen=True)
class Limits:
    accel_up_mps2: float = _spec("float", 4.0, lo=0.1, hi=50.0)
    accel_down_mps2: float = _spec("float", 4.0, lo=0.1, hi=9.8)
    horizontal_accel_mps2: float = _spec("float", 2.0, lo=0.0, hi=20.0)
    min_altitude_m: float = _spec("float", 0.5, lo=0.0, hi=1000.0)
    max_altitude_m: float = _spec("float", 30.0, lo=0.5, hi=10000.0)
    """The altitude envelope: no formation point outside it is ever flown to, and the
    command brakes the vehicle before it leaves it by more than ``envelope_margin_m``."""
    max_climb_mps: float = _spec("float", 2.0, lo=0.05, hi=50.0)
    max_descent_mps: float = _spec("float", 1.5, lo=0.05, hi=50.0)
    """Vertical speed bounds of the command (further bounded by the autopilot's
    WPNAV_SPEED_UP / _DN or MPC_Z_VEL_MAX_UP / _DN, read at start-up)."""
    envelope_margin_m: float = _spec("float", 0.5, lo=0.0, hi=100.0)
    start_altitude_m: float = _spec("float", 2.0, lo=0.3, hi=1000.0)
    """Take-off altitude of the leader; followers take off to start + offset."""


@dataclass(frozen=True)
class ZenohConfig:
    """The ``[zenoh]`` table.  Path values may contain ``{id}``, replaced by the agent's id
    (one file per agent when several agents share a host and a config)."""

    mode: Literal["peer", "client", "router"] = _spec("str", "peer",
                                                      choices=("peer", "client", "router"))
    connect: tuple[str, ...] = _spec("str_list", ())
    listen: tuple[str, ...] = _spec("str_list", ())
    multicast_scouting: bool = _spec("bool", False)
    gossip_scouting: bool = _spec("bool", True)
    """Peers learn each other's locators from their neighbours and connect directly; off:
    only the configured ``connect`` endpoints (and incoming sessions) are used."""
    lease_s: float | None = _spec("float", None, lo=0.1, hi=3600.0)
    reconnect_max_s: float | None = _spec("float", None, lo=0.1, hi=600.0)
    """Longest wait between attempts to reach a lost router/peer [s] (zenoh: up to 4 s)."""
    user_password_file: str | None = _spec("str", None)
    """This agent's zenoh password (one line, mode 600); its zenoh user name is its id."""
    user_password_dictionary: str | None = _spec("str", None)
    """``user:password`` lines of everyone allowed to connect *to* this node (peers that
    listen; in client mode the router holds it)."""
    acl: bool = _spec("bool", False)
    """Load the per-agent access-control policy (each agent publishes only under its own
    key prefix) on this node.  Peer mode only: in client mode the router enforces it.  It
    names each agent by its zenoh user (``user_password_file``) and/or, with ``tls_mtls``, by
    its certificate's common name (both set: a link must show both)."""
    acl_operators: tuple[str, ...] = _spec("name_list", ("operator",))
    """Zenoh user names allowed to send commands to every agent (the monitor's)."""
    tls_root_ca: str | None = _spec("str", None)
    tls_cert: str | None = _spec("str", None)
    tls_key: str | None = _spec("str", None)
    tls_mtls: bool = _spec("bool", False)
    """Mutual TLS: present ``tls_cert`` when connecting and require peers' certificates."""
    tls_verify_name: bool = _spec("bool", True)
    """Check the listener's certificate name (SAN) against the host connected to."""

    def path(self, value: str | None, agent_id: str) -> str | None:
        """``value`` with ``{id}`` replaced by ``agent_id``."""
        return None if value is None else value.replace("{id}", agent_id)


@dataclass(frozen=True)
class MavlinkConfig:
    """``[mavlink]``: MAVLink 2 signing (off unless a key file is given).

    The key file holds 32 raw bytes or 64 hex digits and must not be readable by group or
    others; the key is never on the command line and never logged.  ``{id}`` in the path is
    replaced by the agent's id (per-vehicle keys from one fleet file).  The outgoing signing
    timestamp persists in ``<state_dir>/<agent id>/signing_timestamp``.
    """

    signing_key_file: str | None = _spec("str", None)
    signing_link_id: int = _spec("int", 0, lo=0, hi=255)
    """Link id in our signatures (0..255); a stream is (link id, sysid, compid)."""
    require_signed_telemetry: bool = _spec("bool", True)
    """Drop every unsigned frame from the autopilot (false only for debugging a setup)."""


@dataclass(frozen=True)
class TimingConfig:
    period_s: float = _spec("float", 0.05, lo=0.005, hi=1.0)
    ready_timeout_s: float = _spec("float", 120.0, lo=0.0, hi=3600.0)
    """How long to retry GUIDED/arm while the autopilot is not ready (EKF start-up)."""
    connect_timeout_s: float = _spec("float", 30.0, lo=0.1, hi=3600.0)
    neighbour_stale_s: float = _spec("float", 0.5, lo=0.01, hi=60.0)
    link_lost_s: float = _spec("float", 1.0, lo=0.05, hi=60.0)
    """Autopilot link lost when the position stream is older than this."""
    heartbeat_lost_s: float = _spec("float", 5.0, lo=1.0, hi=60.0)
    """... or when no HEARTBEAT came for this long (1 Hz: five missed, like FS_GCS_TIMEOUT);
    the position stream is the fast detector, HEARTBEATs carry mode and arming.  From half
    this age on, while the position stream is fresh, the agent asks for a HEARTBEAT once a
    second (REQUEST_MESSAGE), so random loss alone rarely reaches the timeout."""


@dataclass(frozen=True)
class FailsafeSettings:
    """``[failsafe]``: the agent's own timers (the autopilot's GUID_TIMEOUT / FS_GCS_TIMEOUT /
    COM_OF_LOSS_T act on their own, after ours)."""

    leader_lost_s: float = _spec("float", 3.0, lo=0.1, hi=600.0)
    leader_land_s: float = _spec("float", 10.0, lo=0.2, hi=3600.0)
    clear_s: float = _spec("float", 1.0, lo=0.0, hi=600.0)
    max_jump_m: float = _spec("float", 5.0, lo=0.01, hi=1e4, lo_open=True)
    max_speed_mps: float = _spec("float", 10.0, lo=0.01, hi=1e3, lo_open=True)
    plausible_margin_m: float = _spec("float", 2.0, lo=0.0, hi=1e4)
    """A neighbour's altitude and leader estimate beyond ``limits`` ± this are implausible."""
    quarantine_after: int = _spec("int", 5, lo=1, hi=10_000)
    """Implausible states within ``quarantine_window_s`` that quarantine a neighbour."""
    quarantine_window_s: float = _spec("float", 2.0, lo=0.01, hi=3600.0)
    quarantine_s: float = _spec("float", 5.0, lo=0.01, hi=3600.0)
    """How long a quarantined neighbour is ignored (keep it below leader_land_s -
    leader_lost_s, so that a wrongly quarantined leader costs a hold, not a landing)."""


@dataclass(frozen=True)
class SwarmConfig:
    name: str = field(metadata=_meta("name", table="swarm"))
    agents: tuple[AgentConfig, ...]
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    """Read after ``[[agents]]`` (its phases name them), not generically."""
    leader_profile: LeaderProfile = field(default_factory=LeaderProfile, metadata=_SECTION)
    learner: LearnerConfig = field(default_factory=LearnerConfig, metadata=_SECTION)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig, metadata=_SECTION)
    limits: Limits = field(default_factory=Limits, metadata=_SECTION)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig, metadata=_SECTION)
    timing: TimingConfig = field(default_factory=TimingConfig, metadata=_SECTION)
    failsafe: FailsafeSettings = field(default_factory=FailsafeSettings, metadata=_SECTION)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig, metadata=_SECTION)
    problem: str = _spec("str", "altitude", choices=("altitude",), table="swarm")
    Q_diag: tuple[float, ...] = _spec("float_list", (0.5, 5.0, 40.0, 20.0), table="weights")
    R_diag: tuple[float, ...] = _spec("float_list", (1.0,), table="weights")
    Q_accel: float = _spec("float", 0.5, lo=0.0, hi=1e6, table="weights")
    """Weight on the actual acceleration (lag state) when the actuator lag is modelled."""
    state_dir: str = _spec("str", "state", table="swarm")
    """Gain stores and signing timestamps, ``<state_dir>/<agent id>/``; relative to the config
    file's folder (:func:`load`)."""
    source: str = ""

    def agent(self, agent_id: str) -> AgentConfig:
        for a in self.agents:
            if a.id == agent_id:
                return a
        known = ", ".join(a.id for a in self.agents)
        raise ConfigError(f"--id {agent_id!r}: no such agent in {self.source or 'the config'}"
                          f" (known: {known})")

    @property
    def leader(self) -> AgentConfig:
        return next(a for a in self.agents if a.role == "leader")

    @property
    def followers(self) -> tuple[AgentConfig, ...]:
        return tuple(a for a in self.agents if a.role == "follower")

    def with_agent(self, agent_id: str, **changes: Any) -> SwarmConfig:
        """A copy with one agent's fields replaced, unchecked (checked: :func:`with_overrides`)."""
        agents = tuple(replace(a, **changes) if a.id == agent_id else a for a in self.agents)
        return replace(self, agents=agents)


class _Section:
    """Typed reads from one TOML table; tracks which keys were used."""

    def __init__(self, where: str, data: Any) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a table, found {type(data).__name__}")
        self.where = where
        self.data = data
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.where}.{_key(key)}" if self.where else _key(key)

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str, kind: str, default: Any = ..., **kw: Any) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise ConfigError(f"{self._name(key)}: required key is missing")
            return default
        return _check(self._name(key), self.data[key], kind, **kw)

    def section(self, key: str) -> _Section:
        self.used.add(key)
        return _Section(self._name(key), self.data.get(key, {}))

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            also = ", ".join(_key(k) for k in extra[1:6]) + (", ..." if extra[6:] else "")
            raise ConfigError(f"{self._name(extra[0])}: unknown key"
                              + (f" (also: {also})" if also else ""))


@dataclass(frozen=True)
class _Bounds:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()


_Bad = Callable[[str], ConfigError]


def _check(name: str, v: Any, kind: str, lo: float | None = None, hi: float | None = None,
           choices: tuple[str, ...] = (), lo_open: bool = False) -> Any:
    """``v`` checked as a value of ``kind`` (a key of :data:`_KINDS`) for key ``name``."""
    def bad(expect: str) -> ConfigError:
        return ConfigError(f"{name}: expected {expect}, found {_show(v)}")

    return _KINDS[kind](name, v, bad, _Bounds(lo, hi, lo_open, choices))


def _str(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if not isinstance(v, str) or not v:
        raise bad("a non-empty string")
    if b.choices and v not in b.choices:
        raise bad("one of " + ", ".join(repr(c) for c in b.choices))
    return v


def _name(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if not isinstance(v, str) or not _NAME_RE.match(v):
        raise bad("a name of 1-32 letters, digits, '-' or '_'")
    return v


def _bool(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if not isinstance(v, bool):
        raise bad("true or false")
    return v


def _in_range(v: float, bad: _Bad, b: _Bounds) -> None:
    below = b.lo is not None and (v < b.lo or (b.lo_open and v == b.lo))
    if below or (b.hi is not None and v > b.hi):
        left = "(" if b.lo_open else "["
        raise bad(f"a number in {left}{b.lo}, {b.hi if b.hi is not None else 'inf'}]")


def _int(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if isinstance(v, bool) or not isinstance(v, int):
        raise bad("an integer")
    _in_range(v, bad, b)
    return v


def _float(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad("a number")
    if isinstance(v, float) and not math.isfinite(v):
        raise bad("a finite number")
    _in_range(v, bad, b)
    return float(v)


def _str_list(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
        raise bad("a list of strings")
    return tuple(v)


def _name_list(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    return tuple(_check(name, s, "name") for s in _str_list(name, v, bad, b))


def _float_list(name: str, v: Any, bad: _Bad, b: _Bounds) -> Any:
    if (not isinstance(v, list) or not v or not all(
            isinstance(s, (int, float)) and not isinstance(s, bool) and _finite(s)
            for s in v)):
        raise bad("a non-empty list of finite numbers")
    return tuple(float(s) for s in v)


_KINDS: Mapping[str, Callable[[str, Any, _Bad, _Bounds], Any]] = {
    "str": _str, "name": _name, "bool": _bool, "int": _int, "float": _float,
    "str_list": _str_list, "name_list": _name_list, "float_list": _float_list,
}
"""Field kind -> its check (the clean value, or a :class:`ConfigError` naming the key)."""


def _finite(x: float) -> bool:
    try:
        return math.isfinite(x)
    except OverflowError:  # an integer beyond the float range
        return False



def _bounds(f: Field[Any]) -> dict[str, Any]:
    m = f.metadata
    return {"lo": m["lo"], "hi": m["hi"], "lo_open": m["lo_open"], "choices": m["choices"]}


def _read(cls: type, sec: _Section, table: str | None = None) -> dict[str, Any]:
    """Every :func:`_spec` field of ``cls`` (of TOML table ``table``) read from ``sec``: a
    missing key takes the field's default, a field without one is required."""
    out: dict[str, Any] = {}
    for f in fields(cls):
        if "kind" not in f.metadata or f.metadata["table"] != table:
            continue
        default = ... if f.default is MISSING else f.default
        out[f.name] = sec.get(f.name, f.metadata["kind"], default, **_bounds(f))
    return out


def _read_section(top: _Section, key: str, cls: type[_T]) -> _T:
    sec = top.section(key)
    values = _read(cls, sec)
    sec.done()
    return cls(**values)


def parse(data: Mapping[str, Any], source: str = "") -> SwarmConfig:
    """Build a :class:`SwarmConfig` from a parsed TOML mapping, validating everything."""
    top = _Section("", data)
    version = top.get("version", "int")
    if version != CONFIG_VERSION:
        raise ConfigError(f"version: this swarm-service reads version {CONFIG_VERSION} files, "
                          f"found {_show(version)}")
    top_fields: dict[str, Any] = {}
    for table in ("swarm", "weights"):
        sec = top.section(table)
        top_fields.update(_read(SwarmConfig, sec, table))
        sec.done()
    for f in fields(SwarmConfig):
        if f.metadata.get("section"):
            top_fields[f.name] = _read_section(top, f.name, cast(type, f.default_factory))
    agents = _read_agents(data.get("agents"))
    top.used.add("agents")
    _check_agents(agents)
    topology = _read_topology(top.section("topology"), agents)
    top.done()
    cfg = SwarmConfig(agents=agents, topology=topology, source=source, **top_fields)
    _validate(cfg)
    return cfg


def _read_agents(raw: Any) -> tuple[AgentConfig, ...]:
    if not isinstance(raw, list) or not raw:
        raise ConfigError("agents: expected at least one [[agents]] table")
    agents = []
    for i, ra in enumerate(raw):
        sa = _Section(f"agents[{i}]", ra)
        agents.append(AgentConfig(**_read(AgentConfig, sa)))
        sa.done()
    return tuple(agents)


def _read_topology(tp: _Section, agents: tuple[AgentConfig, ...]) -> TopologyConfig:
    values = _read(TopologyConfig, tp)
    raw_phases = tp.data.get("phases", [])
    tp.used.add("phases")
    tp.done()
    phases: list[Phase] = []
    if values["kind"] == "switching" and values["preset"] == "paper":
        fl = [a.id for a in agents if a.role == "follower"]
        if len(fl) != 2:
            raise ConfigError("topology.preset: 'paper' (T1/T2) needs exactly 2 followers, "
                              f"found {len(fl)}; give explicit [[topology.phases]]")
        lead = next(a.id for a in agents if a.role == "leader")
        dwell = values["dwell_s"]
        phases = [Phase(dwell, ((fl[0], lead),)), Phase(dwell, ((fl[1], lead),))]
    elif values["kind"] == "switching":
        if not isinstance(raw_phases, list) or not raw_phases:
            raise ConfigError("topology.phases: a switching topology needs at least one "
                              "[[topology.phases]] (or preset = 'paper')")
        for j, rp in enumerate(raw_phases):
            ps = _Section(f"topology.phases[{j}]", rp)
            d = _read(Phase, ps)
            ed = ps.data.get("edges")
            ps.used.add("edges")
            ps.done()
            if not isinstance(ed, list) or not all(
                    isinstance(e, list) and len(e) == 2 and all(isinstance(s, str) for s in e)
                    for e in ed):
                raise ConfigError(f"topology.phases[{j}].edges: expected a list of "
                                  "[listener, talker] pairs")
            phases.append(Phase(edges=tuple((e[0], e[1]) for e in ed), **d))
    return TopologyConfig(phases=tuple(phases), **values)


# ------------------------------------------------------------------ cross-field rules


@dataclass(frozen=True)
class _Order:
    """``lo <= hi`` (``strict``: ``lo < hi``) between two keys of one config.  A file that
    breaks it is told at ``blame`` (``"lo"`` or ``"hi"``); an override of either key is told
    at its own flag, so each message says what to change."""

    lo: str
    hi: str
    strict: bool
    blame: Literal["lo", "hi"]
    hi_says: str
    lo_says: str
    why: str = ""

    def check(self, cfg: SwarmConfig, names: Mapping[str, str]) -> None:
        a, b = _value(cfg, self.lo), _value(cfg, self.hi)
        if a < b or (a == b and not self.strict):
            return
        # an override of one side is told at its own flag; else the rule's key is
        on_lo = self.lo in names if (self.lo in names) != (self.hi in names) \
            else self.blame == "lo"
        why = f"; {self.why}" if self.why else ""
        if on_lo:
            op = ">=" if self.strict else ">"
            raise ConfigError(f"{names.get(self.lo, self.lo)}: {self.lo_says} {self.hi} "
                              f"({a} {op} {b}){why}")
        op = "<=" if self.strict else "<"
        raise ConfigError(f"{names.get(self.hi, self.hi)}: {self.hi_says} {self.lo} "
                          f"({b} {op} {a}){why}")


def _value(cfg: SwarmConfig, key: str) -> Any:
    section, name = key.split(".")
    return getattr(getattr(cfg, section), name)


_ORDERS = (
    _Order("timing.period_s", "timing.neighbour_stale_s", False, "hi", "must be at least",
           "must be at most", "every neighbour state would be stale before the next tick"),
    _Order("failsafe.leader_lost_s", "failsafe.leader_land_s", True, "hi",
           "must be longer than", "must be shorter than"),
    _Order("leader_profile.low_m", "leader_profile.high_m", False, "hi", "must be >=",
           "must be <="),
    _Order("limits.min_altitude_m", "limits.max_altitude_m", True, "lo", "must be above",
           "must be below"),
)


def _validate(cfg: SwarmConfig, names: Mapping[str, str] | None = None) -> None:
    """Every rule across fields, on a built config (after :func:`parse` and after
    :func:`with_overrides`; ``names``: overridden key -> the flag that set it)."""
    names = names or {}
    for rule in _ORDERS:
        rule.check(cfg, names)
    _check_weights(cfg)
    _check_zenoh(cfg.zenoh)
    _check_agents(cfg.agents)
    _check_topology(cfg.agents, cfg.topology)
    _check_paths_to_leader(cfg.agents, cfg.topology)
    _check_formation_altitudes(cfg.agents, cfg.limits, cfg.leader_profile)
    _check_distinct_endpoints(cfg.agents)


def _check_weights(cfg: SwarmConfig) -> None:
    Q, R = cfg.Q_diag, cfg.R_diag
    if len(Q) != 4 or any(q < 0 for q in Q):
        raise ConfigError("weights.Q_diag: expected 4 non-negative numbers, found "
                          f"{_show(list(Q))}")
    if len(R) != 1 or R[0] <= 0:
        raise ConfigError(f"weights.R_diag: expected 1 positive number, found {_show(list(R))}")


def _check_agents(agents: tuple[AgentConfig, ...]) -> None:
    """Unique ids and SYSIDs, exactly one leader, at offset 0."""
    ids = [a.id for a in agents]
    for i, a in enumerate(agents):
        if ids.index(a.id) != i:
            raise ConfigError(f"agents[{i}].id: duplicate agent id {a.id!r}")
    sysids = [a.sysid for a in agents]
    for i, a in enumerate(agents):
        if sysids.index(a.sysid) != i:
            raise ConfigError(f"agents[{i}].sysid: SYSID {a.sysid} is already used by "
                              f"{agents[sysids.index(a.sysid)].id!r}; a SYSID must be unique")
    leaders = [a for a in agents if a.role == "leader"]
    if len(leaders) != 1:
        raise ConfigError(f"agents: expected exactly one leader, found {len(leaders)}")
    if leaders[0].offset_m != 0.0:
        raise ConfigError(f"agents[{ids.index(leaders[0].id)}].offset_m: the leader defines "
                          "the formation; its offset must be 0")


def _check_topology(agents: tuple[AgentConfig, ...], topology: TopologyConfig) -> None:
    """Every edge names known agents; the leader listens to no one."""
    ids = [a.id for a in agents]
    lead = next(a.id for a in agents if a.role == "leader")
    if topology.kind == "switching":
        for j, ph in enumerate(topology.phases):
            for li, ta in ph.edges:
                for who in (li, ta):
                    if who not in ids:
                        raise ConfigError(f"topology.phases[{j}].edges: unknown agent {_show(who)}")
                if li == lead:
                    raise ConfigError(f"topology.phases[{j}].edges: the leader listens to no one")
        return
    for i, a in enumerate(agents):
        for nb in a.neighbours:
            if nb not in ids or nb == a.id:
                raise ConfigError(f"agents[{i}].neighbours: unknown agent {_show(nb)}")
        if a.role == "leader" and a.neighbours:
            raise ConfigError(f"agents[{i}].neighbours: the leader listens to no one")


# ------------------------------------------------------------------ command-line overrides


@dataclass(frozen=True)
class Override:
    """One command-line value for a config key: ``timing.period_s``, ``learner.kind``, or
    ``agent.<field>`` (the agent the process runs as)."""

    key: str
    value: object
    flag: str
    """How the user spelled it (``--period-s``): every error about it names this."""


def _field_of(key: str) -> tuple[str, Field[Any]]:
    section, _, name = key.partition(".")
    cls = AgentConfig if section == "agent" else next(
        (cast(type, f.default_factory) for f in fields(SwarmConfig)
         if f.name == section and f.metadata.get("section")), None)
    spec = next((f for f in fields(cls) if f.name == name and "kind" in f.metadata), None) \
        if cls is not None else None
    if spec is None:
        raise AssertionError(f"{key}: not an overridable config key")
    return section, spec


def check_value(key: str, value: object, flag: str) -> Any:
    """``value`` checked against the bounds of config key ``key`` (named ``flag`` in the
    error); returns it as the config holds it (floats as floats, lists as tuples)."""
    _, f = _field_of(key)
    return _check(flag, value, f.metadata["kind"], **_bounds(f))


def with_overrides(cfg: SwarmConfig, overrides: Iterable[Override],
                   agent_id: str | None = None) -> SwarmConfig:
    """A copy of ``cfg`` with command-line values applied through the file's own checks:
    each value against its field's bounds, then every cross-field rule again (an error
    names the flag when the rule is about it)."""
    names: dict[str, str] = {}
    for ov in overrides:
        section, f = _field_of(ov.key)
        value = check_value(ov.key, ov.value, ov.flag)
        if section == "agent":
            if agent_id is None:
                raise AssertionError(f"{ov.key}: an agent override needs agent_id")
            cfg.agent(agent_id)  # a clear error for an unknown id
            cfg = cfg.with_agent(agent_id, **{f.name: value})
        else:
            cfg = replace(cfg, **{section: replace(getattr(cfg, section), **{f.name: value})})
        names[ov.key] = ov.flag
    _validate(cfg, names)
    return cfg


def _check_paths_to_leader(agents: Sequence[AgentConfig], topology: TopologyConfig) -> None:
    """Every follower must hear the leader, directly or through other followers (in a
    switching topology: in the union of its graphs); otherwise its observer never learns the
    leader's state and it hovers off formation forever."""
    lead = next(a.id for a in agents if a.role == "leader")
    talkers: dict[str, set[str]] = {a.id: set() for a in agents}
    if topology.kind == "static":
        for a in agents:
            talkers[a.id].update(a.neighbours)
    else:
        for ph in topology.phases:
            for li, ta in ph.edges:
                talkers[li].add(ta)
    reaches = {lead}  # who hears the leader: grow until nothing changes (N rounds at most)
    for _ in agents:
        grown = {a for a, ts in talkers.items() if ts & reaches} | reaches
        if grown == reaches:
            break
        reaches = grown
    for i, a in enumerate(agents):
        if a.id in reaches:
            continue
        heard = ", ".join(sorted(talkers[a.id])) or "no one"
        if topology.kind == "static":
            raise ConfigError(f"agents[{i}].neighbours: {a.id!r} has no path to the leader "
                              f"{lead!r} (it listens to {heard}, and none of them hears the "
                              "leader); it would hover off formation forever")
        raise ConfigError(f"topology.phases: {a.id!r} has no path to the leader {lead!r} in "
                          f"any phase nor their union (it listens to {heard}); it would "
                          "hover off formation forever")


def _check_formation_altitudes(agents: Sequence[AgentConfig], limits: Limits,
                               profile: LeaderProfile) -> None:
    """Every formation altitude (take-off: start + offset; in flight: the leader's profile
    + offset) must lie inside ``[limits.min_altitude_m, limits.max_altitude_m]``: the
    envelope would clip a point outside it, and the drone would never reach formation."""
    lo, hi = limits.min_altitude_m, limits.max_altitude_m
    for i, a in enumerate(agents):
        for what, base in (("limits.start_altitude_m", limits.start_altitude_m),
                           ("leader_profile.low_m", profile.low_m),
                           ("leader_profile.high_m", profile.high_m)):
            alt = base + a.offset_m
            if lo <= alt <= hi:
                continue
            key = f"agents[{i}].offset_m" if a.role == "follower" else what
            where = (f"{what} + agents[{i}].offset_m = {base:g} + {a.offset_m:g} = {alt:g} m"
                     if a.role == "follower" else f"{what} = {alt:g} m (the leader)")
            side = (("below the ground" if alt < 0 else "below limits.min_altitude_m")
                    if alt < lo else "above limits.max_altitude_m")
            raise ConfigError(f"{key}: the formation altitude {where} is {side} "
                              f"({lo:g}..{hi:g} m)")


_LOOPBACK = {"localhost": "127.0.0.1", "ip6-localhost": "::1"}
_ANY_HOST = frozenset({"0.0.0.0", "::", ""})


def _same_socket(a: tuple[str, str, str, str], b: tuple[str, str, str, str]) -> bool:
    """(role, transport, host, port) of two endpoints: the same socket?  A wildcard bind
    (0.0.0.0) takes its port on every address of the host."""
    if a[:2] != b[:2] or a[3] != b[3]:
        return False
    return a[2] == b[2] or (a[0] == "bind" and (a[2] in _ANY_HOST or b[2] in _ANY_HOST))


def _mavlink_socket(text: str) -> tuple[str, str, str, str] | None:
    """The socket of a MAVLink connection string; None for serial devices (per host: a
    fleet file gives every companion computer the same UART) and unparseable strings (the
    agent reports those when it connects)."""
    from swarm_service.mavlink.endpoints import EndpointKind, parse_endpoint

    try:
        e = parse_endpoint(text)
    except ValueError:
        return None
    if not e.is_network:
        return None
    role = "bind" if e.kind in (EndpointKind.UDPIN, EndpointKind.TCPIN) else "connect"
    transport = "tcp" if e.kind in (EndpointKind.TCP, EndpointKind.TCPIN) else "udp"
    host = e.host.lower()
    return role, transport, _LOOPBACK.get(host, host), str(e.port)


def _zenoh_socket(text: str) -> tuple[str, str, str, str] | None:
    """The socket of a zenoh listen endpoint ``proto/host:port[?…][#…]``; None when it has
    no fixed port (``:0``) or cannot be read (the bus reports those)."""
    proto, sep, rest = text.strip().partition("/")
    host, colon, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    if not sep or not colon or not (port.isascii() and port.isdigit() and len(port) <= 5):
        return None  # (str.isdigit alone takes '²'; int() refuses 4300+ digits)
    if int(port) == 0:
        return None
    host = host.lower().strip("[]")
    return "bind", proto.lower(), _LOOPBACK.get(host, host), str(int(port))


def _check_distinct_endpoints(agents: Sequence[AgentConfig]) -> None:
    """Two agents on one MAVLink endpoint fly one vehicle (or wait for a SYSID that never
    comes); two on one zenoh listen endpoint cannot both bind it."""
    seen: list[tuple[tuple[str, str, str, str], int, str]] = []
    for i, a in enumerate(agents):
        sock = _mavlink_socket(a.mavlink)
        if sock is None:
            continue
        for other, j, text in seen:
            if _same_socket(sock, other):
                raise ConfigError(f"agents[{i}].mavlink: {a.mavlink!r} is the MAVLink endpoint "
                                  f"of {agents[j].id!r} too (agents[{j}].mavlink = {text!r}); "
                                  "each agent needs its own autopilot connection")
        seen.append((sock, i, a.mavlink))
    listening: list[tuple[tuple[str, str, str, str], int, str]] = []
    for i, a in enumerate(agents):
        mine = [(z, _zenoh_socket(z)) for z in a.zenoh_listen]
        for text, sock in mine:
            if sock is None:
                continue
            for other, j, other_text in listening:
                if _same_socket(sock, other):
                    raise ConfigError(
                        f"agents[{i}].zenoh_listen: {text!r} is a listen endpoint of "
                        f"{agents[j].id!r} too (agents[{j}].zenoh_listen: {other_text!r}); "
                        "two agents cannot listen on one endpoint")
        listening += [(sock, i, text) for text, sock in mine if sock is not None]


def _check_zenoh(z: ZenohConfig) -> None:
    """Cross-field rules of ``[zenoh]`` (each error names the keys)."""
    if z.acl and z.multicast_scouting:
        raise ConfigError("zenoh.acl: access control needs zenoh.multicast_scouting = false "
                          "(a peer discovered by multicast would bypass the ACL)")
    if z.acl and z.mode == "client":
        raise ConfigError("zenoh.acl: a client does not enforce the ACL, its router does; "
                          "load the ACL in the router's config (deploy/zenoh/router-*.json5)")
    if z.acl and z.user_password_file is None and not z.tls_mtls:
        raise ConfigError("zenoh.acl: the ACL matches authenticated names (zenoh user names, "
                          "or certificate common names under mutual TLS); set "
                          "zenoh.user_password_file (and _dictionary) or zenoh.tls_mtls")
    if z.user_password_dictionary is not None and z.user_password_file is None:
        raise ConfigError("zenoh.user_password_dictionary: needs zenoh.user_password_file "
                          "(this agent's own password)")
    if (z.tls_cert is None) != (z.tls_key is None):
        raise ConfigError("zenoh.tls_cert and zenoh.tls_key go together")
    if (z.tls_cert is not None or z.tls_mtls) and z.tls_root_ca is None:
        raise ConfigError("zenoh.tls_root_ca: required with zenoh.tls_cert / zenoh.tls_mtls")
    if z.tls_mtls and z.tls_cert is None:
        raise ConfigError("zenoh.tls_mtls: mutual TLS needs zenoh.tls_cert and zenoh.tls_key")


def load(path: str | Path) -> SwarmConfig:
    """Read and validate a swarm TOML file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read ({e.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from None
    except ValueError as e:  # tomllib lets int()'s digit limit through (> 4300 digits)
        raise ConfigError(f"{p}: invalid TOML: {str(e).split(':')[0]}") from None
    return with_state_dir_beside(parse(data, str(p)), p)


def with_state_dir_beside(cfg: SwarmConfig, path: Path) -> SwarmConfig:
    """``swarm.state_dir`` when relative is taken from the config file's folder, not from
    wherever the command was started: every agent, ``swarm launch`` and a later restart find
    the same gain stores whatever their working directory (pure)."""
    sd = Path(cfg.state_dir)
    if sd.is_absolute():
        return cfg
    return replace(cfg, state_dir=os.path.abspath(path.parent / sd))


def state_sources(cfg: SwarmConfig, agent_id: str) -> tuple[str, ...]:
    """Every agent whose state ``agent_id`` ever reads: its neighbours in any topology phase
    and the leader (formation error).  The agent subscribes to these only, so that a swarm's
    Zenoh traffic per agent grows with its neighbourhood, not with the swarm."""
    if cfg.topology.kind == "static":
        nbs = set(cfg.agent(agent_id).neighbours)
    else:
        nbs = {ta for ph in cfg.topology.phases for li, ta in ph.edges if li == agent_id}
    nbs.add(cfg.leader.id)
    nbs.discard(agent_id)
    return tuple(sorted(nbs))


def neighbours_at(cfg: SwarmConfig, agent_id: str, t_s: float) -> tuple[str, ...]:
    """Who ``agent_id`` listens to at time ``t_s`` (wall-clock seconds for switching)."""
    if cfg.topology.kind == "static":
        return cfg.agent(agent_id).neighbours
    phases = cfg.topology.phases
    period = sum(p.dwell_s for p in phases)
    tau = t_s % period
    for ph in phases:
        if tau < ph.dwell_s:
            return tuple(ta for li, ta in ph.edges if li == agent_id)
        tau -= ph.dwell_s
    return tuple(ta for li, ta in phases[-1].edges if li == agent_id)
