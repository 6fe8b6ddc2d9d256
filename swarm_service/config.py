"""The one swarm configuration parser: a versioned TOML file read into frozen dataclasses.

Every unknown key and every bad value is a :class:`~swarm_service.errors.ConfigError` that
names it (``agents[1].sysid: expected an integer in 1..255, found 'x'``).  Required fields
have no default; units are in the field names.  ``deploy/swarm.toml`` is the commented
reference.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from swarm_service.errors import ConfigError

CONFIG_VERSION = 1
Role = Literal["leader", "follower"]
LearnerKind = Literal["rls", "rls-paper", "qr-solver", "fixed"]
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_BARE_KEY_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_MAX_SHOWN = 80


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


@dataclass(frozen=True)
class AgentConfig:
    """One drone."""

    id: str
    role: Role
    mavlink: str
    """pymavlink-style connection string: ``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550``…"""
    sysid: int
    """Expected SYSID of the autopilot; the agent talks as (sysid, component 191)."""
    offset_m: float = 0.0
    """Formation offset: altitude above (+) or below (-) the leader [m]."""
    neighbours: tuple[str, ...] = ()
    """Static topology: agents this one listens to (followers only)."""
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    hold_north_m: float | None = None
    """Horizontal hold point (local NED north); default: where the drone is at take-off."""
    hold_east_m: float | None = None
    signing_key_file: str | None = None
    """MAVLink 2 signing key of this vehicle (overrides ``[mavlink] signing_key_file``)."""


@dataclass(frozen=True)
class Phase:
    """One graph of a switching schedule: who listens to whom, for ``dwell_s``."""

    dwell_s: float
    edges: tuple[tuple[str, str], ...]
    """(listener, talker) pairs."""


@dataclass(frozen=True)
class TopologyConfig:
    kind: Literal["static", "switching"] = "static"
    preset: Literal["paper", "custom"] = "custom"
    phases: tuple[Phase, ...] = ()
    observer_gain: float = 5.0
    """Weight ``a_ij`` of every edge in eq. (9) [1/s] (the paper's Laplacians use 1)."""


@dataclass(frozen=True)
class LeaderProfile:
    """The A→B→A reference ``h*(t) = (low+high)/2 - (high-low)/2 cos(2π t/period)``."""

    low_m: float = 2.0
    high_m: float = 3.0
    period_s: float = 30.0
    kp_per_s2: float = 4.0
    kv_per_s: float = 3.0


@dataclass(frozen=True)
class LearnerConfig:
    kind: LearnerKind = "rls"
    mu: float = 0.998
    warmup_samples: int = 100
    min_samples_per_policy: int = 40
    window_samples: int = 1000
    """Not used by ``rls`` any more (its critic keeps its whole history, weighted by ``mu``);
    still accepted so that older configs load."""
    deadline_s: float | None = None
    """Budget of one learner step [s]; default half the control period."""
    exploration_u: float = 0.2
    """Exploration amplitude added to u (units of u; a_z = b u) while learning."""
    qr_batch_s: float = 5.0
    """qr-solver: data window before its one batch update [s]."""
    inject_delay_ms: float = 0.0
    """Test-only: delay every learner step by this much (shows the deadline fallback)."""
    max_consecutive_rejections: int = 60
    trust_region: float = 25.0
    reference_radius: float = 0.5
    """Candidates farther than this (relative) from the nominal Riccati gain are rejected."""
    linear_features: bool = True
    """Give the LSTD-Q critic linear features too (unbiased under constant disturbances)."""
    exogenous: bool = True
    """Give the LSTD-Q critic the formation point's climb rate as an extra state (drag and
    other real-vehicle terms act on it; without it the critic is biased by them)."""
    relearn_after_s: float = 10.0
    """After a freeze, restart with a fresh critic this much later (0: never)."""
    max_relearns: int = 3
    """Restarts allowed without an accepted update in between; then the freeze stays."""
    p_trust_region: float = 10.0
    """A candidate whose P is farther than this (relative, Frobenius) from the model's
    Riccati P is rejected; ``p_diverged_after`` of them in a row freeze learning."""
    p_diverged_after: int = 3
    restart_after_rejections: int = 10
    """A critic that proposed this many rejected candidates in a row is replaced by a fresh
    one (the gain in use flies on; counts as a restart, at most ``max_relearns`` without an
    accepted update; 0: never)."""
    plant_change_mps2: float = 0.3
    """A step of the filter's disturbance estimate this large means the vehicle changed
    (a payload): learning freezes, the vehicle is identified anew, the critic restarts
    centred on the new operating point (0: off)."""
    plant_change_settle_s: float = 5.0
    """Shortest identification window after a change (at most twice this)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """The vertical Kalman filter and the actuator model the learner assumes."""

    actuator_lag_s: float | None = None
    """First-order lag of the autopilot's acceleration response [s].  Unset (the default):
    identified in flight from the first ``identify_s`` of exploration data, starting from
    ``INITIAL_LAG_S``; a number: that lag, not identified (0 = none, no filter)."""
    identify_s: float = 8.0
    """Seconds of regular flight the lag is identified over before learning starts."""
    sensor_noise_p_m: float = 0.005
    sensor_noise_v_mps: float = 0.01
    process_noise_v: float = 1e-5
    """Variance per step the filter allows the climb rate beyond its model [(m/s)²].  Lower
    filters more (the critic's gain error fell from 0.25 to 0.06-0.11 going from 1e-4 to
    1e-5, offline) and leans more on the model, hence the disturbance state."""
    disturbance_noise: float = 1e-5
    """Variance per step of the acceleration-disturbance state [(m/s²)²]; 0: no such state
    (and no payload-change detection)."""


@dataclass(frozen=True)
class Limits:
    accel_up_mps2: float = 4.0
    accel_down_mps2: float = 4.0
    horizontal_accel_mps2: float = 2.0
    min_altitude_m: float = 0.5
    max_altitude_m: float = 30.0
    """The altitude envelope: no formation point outside it is ever flown to, and the
    command brakes the vehicle before it leaves it by more than ``envelope_margin_m``."""
    max_climb_mps: float = 2.0
    max_descent_mps: float = 1.5
    """Vertical speed bounds of the command (further bounded by the autopilot's
    WPNAV_SPEED_UP / _DN or MPC_Z_VEL_MAX_UP / _DN, read at start-up)."""
    envelope_margin_m: float = 0.5
    start_altitude_m: float = 2.0
    """Take-off altitude of the leader; followers take off to start + offset."""


@dataclass(frozen=True)
class ZenohConfig:
    """The ``[zenoh]`` table.  Path values may contain ``{id}``, replaced by the agent's id
    (one file per agent when several agents share a host and a config)."""

    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    """Peers learn each other's locators from their neighbours and connect directly; off:
    only the configured ``connect`` endpoints (and incoming sessions) are used."""
    lease_s: float | None = None
    reconnect_max_s: float | None = None
    """Longest wait between attempts to reach a lost router/peer [s] (zenoh: up to 4 s)."""
    user_password_file: str | None = None
    """This agent's zenoh password (one line, mode 600); its zenoh user name is its id."""
    user_password_dictionary: str | None = None
    """``user:password`` lines of everyone allowed to connect *to* this node (peers that
    listen; in client mode the router holds it)."""
    acl: bool = False
    """Load the per-agent access-control policy (each agent publishes only under its own
    key prefix) on this node.  Peer mode only: in client mode the router enforces it.  It
    names each agent by its zenoh user (``user_password_file``) and/or, with ``tls_mtls``, by
    its certificate's common name (both set: a link must show both)."""
    acl_operators: tuple[str, ...] = ("operator",)
    """Zenoh user names allowed to send commands to every agent (the monitor's)."""
    tls_root_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    tls_mtls: bool = False
    """Mutual TLS: present ``tls_cert`` when connecting and require peers' certificates."""
    tls_verify_name: bool = True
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

    signing_key_file: str | None = None
    signing_link_id: int = 0
    """Link id in our signatures (0..255); a stream is (link id, sysid, compid)."""
    require_signed_telemetry: bool = True
    """Drop every unsigned frame from the autopilot (false only for debugging a setup)."""


@dataclass(frozen=True)
class TimingConfig:
    period_s: float = 0.05
    ready_timeout_s: float = 120.0
    """How long to retry GUIDED/arm while the autopilot is not ready (EKF start-up)."""
    connect_timeout_s: float = 30.0
    neighbour_stale_s: float = 0.5
    link_lost_s: float = 1.0
    """Autopilot link lost when the position stream is older than this."""
    heartbeat_lost_s: float = 5.0
    """... or when no HEARTBEAT came for this long (1 Hz: five missed, like FS_GCS_TIMEOUT);
    the position stream is the fast detector, HEARTBEATs carry mode and arming.  From half
    this age on, while the position stream is fresh, the agent asks for a HEARTBEAT once a
    second (REQUEST_MESSAGE), so random loss alone rarely reaches the timeout."""


@dataclass(frozen=True)
class FailsafeSettings:
    """``[failsafe]``: the agent's own timers (the autopilot's GUID_TIMEOUT / FS_GCS_TIMEOUT /
    COM_OF_LOSS_T act on their own, after ours)."""

    leader_lost_s: float = 3.0
    leader_land_s: float = 10.0
    clear_s: float = 1.0
    max_jump_m: float = 5.0
    max_speed_mps: float = 10.0
    plausible_margin_m: float = 2.0
    """A neighbour's altitude and leader estimate beyond ``limits`` ± this are implausible."""
    quarantine_after: int = 5
    """Implausible states within ``quarantine_window_s`` that quarantine a neighbour."""
    quarantine_window_s: float = 2.0
    quarantine_s: float = 5.0
    """How long a quarantined neighbour is ignored (keep it below leader_land_s -
    leader_lost_s, so that a wrongly quarantined leader costs a hold, not a landing)."""


@dataclass(frozen=True)
class SwarmConfig:
    name: str
    agents: tuple[AgentConfig, ...]
    topology: TopologyConfig = field(default_factory=TopologyConfig)
    leader_profile: LeaderProfile = field(default_factory=LeaderProfile)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    limits: Limits = field(default_factory=Limits)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    failsafe: FailsafeSettings = field(default_factory=FailsafeSettings)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    problem: str = "altitude"
    Q_diag: tuple[float, ...] = (0.5, 5.0, 40.0, 20.0)
    R_diag: tuple[float, ...] = (1.0,)
    Q_accel: float = 0.5
    """Weight on the actual acceleration (lag state) when the actuator lag is modelled."""
    state_dir: str = "state"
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
        """A copy with one agent's fields replaced (CLI overrides)."""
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


def _check(name: str, v: Any, kind: str, lo: float | None = None, hi: float | None = None,
           choices: tuple[str, ...] = (), lo_open: bool = False) -> Any:
    def bad(expect: str) -> ConfigError:
        return ConfigError(f"{name}: expected {expect}, found {_show(v)}")

    if kind == "str":
        if not isinstance(v, str) or not v:
            raise bad("a non-empty string")
        if choices and v not in choices:
            raise bad("one of " + ", ".join(repr(c) for c in choices))
        return v
    if kind == "name":
        if not isinstance(v, str) or not _NAME_RE.match(v):
            raise bad("a name of 1-32 letters, digits, '-' or '_'")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if kind in ("int", "float"):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (
                kind == "int" and not isinstance(v, int)):
            raise bad("an integer" if kind == "int" else "a number")
        if isinstance(v, float) and not math.isfinite(v):
            raise bad("a finite number")
        rng = ""
        if lo is not None and (v < lo or (lo_open and v == lo)):
            rng = "bad"
        if hi is not None and v > hi:
            rng = "bad"
        if rng:
            left = "(" if lo_open else "["
            raise bad(f"a number in {left}{lo}, {hi if hi is not None else 'inf'}]")
        return v if kind == "int" else float(v)
    if kind == "str_list":
        if not isinstance(v, list) or not all(isinstance(s, str) and s for s in v):
            raise bad("a list of strings")
        return tuple(v)
    if kind == "float_list":
        if (not isinstance(v, list) or not v or not all(
                isinstance(s, (int, float)) and not isinstance(s, bool) and _finite(s)
                for s in v)):
            raise bad("a non-empty list of finite numbers")
        return tuple(float(s) for s in v)
    raise AssertionError(kind)


def _finite(x: float) -> bool:
    try:
        return math.isfinite(x)
    except OverflowError:  # an integer beyond the float range
        return False


def parse(data: Mapping[str, Any], source: str = "") -> SwarmConfig:
    """Build a :class:`SwarmConfig` from a parsed TOML mapping, validating everything."""
    top = _Section("", data)
    version = top.get("version", "int")
    if version != CONFIG_VERSION:
        raise ConfigError(f"version: this swarm-service reads version {CONFIG_VERSION} files, "
                          f"found {_show(version)}")
    sw = top.section("swarm")
    name = sw.get("name", "name")
    problem = sw.get("problem", "str", "altitude", choices=("altitude",))
    state_dir = sw.get("state_dir", "str", "state")
    sw.done()

    t = top.section("timing")
    timing = TimingConfig(
        period_s=t.get("period_s", "float", 0.05, lo=0.005, hi=1.0),
        ready_timeout_s=t.get("ready_timeout_s", "float", 120.0, lo=0.0, hi=3600.0),
        connect_timeout_s=t.get("connect_timeout_s", "float", 30.0, lo=0.1, hi=3600.0),
        neighbour_stale_s=t.get("neighbour_stale_s", "float", 0.5, lo=0.01, hi=60.0),
        link_lost_s=t.get("link_lost_s", "float", 1.0, lo=0.05, hi=60.0),
        heartbeat_lost_s=t.get("heartbeat_lost_s", "float", 5.0, lo=1.0, hi=60.0),
    )
    t.done()
    if timing.neighbour_stale_s < timing.period_s:
        raise ConfigError(f"timing.neighbour_stale_s: must be at least timing.period_s "
                          f"({timing.neighbour_stale_s} < {timing.period_s}); every neighbour "
                          "state would be stale before the next tick")

    fs = top.section("failsafe")
    failsafe = FailsafeSettings(
        leader_lost_s=fs.get("leader_lost_s", "float", 3.0, lo=0.1, hi=600.0),
        leader_land_s=fs.get("leader_land_s", "float", 10.0, lo=0.2, hi=3600.0),
        clear_s=fs.get("clear_s", "float", 1.0, lo=0.0, hi=600.0),
        max_jump_m=fs.get("max_jump_m", "float", 5.0, lo=0.01, hi=1e4, lo_open=True),
        max_speed_mps=fs.get("max_speed_mps", "float", 10.0, lo=0.01, hi=1e3, lo_open=True),
        plausible_margin_m=fs.get("plausible_margin_m", "float", 2.0, lo=0.0, hi=1e4),
        quarantine_after=fs.get("quarantine_after", "int", 5, lo=1, hi=10_000),
        quarantine_window_s=fs.get("quarantine_window_s", "float", 2.0, lo=0.01, hi=3600.0),
        quarantine_s=fs.get("quarantine_s", "float", 5.0, lo=0.01, hi=3600.0),
    )
    fs.done()
    if failsafe.leader_land_s <= failsafe.leader_lost_s:
        raise ConfigError("failsafe.leader_land_s: must be longer than failsafe.leader_lost_s "
                          f"({failsafe.leader_land_s} <= {failsafe.leader_lost_s})")

    lp = top.section("leader_profile")
    profile = LeaderProfile(
        low_m=lp.get("low_m", "float", 2.0, lo=0.2, hi=1000.0),
        high_m=lp.get("high_m", "float", 3.0, lo=0.2, hi=1000.0),
        period_s=lp.get("period_s", "float", 30.0, lo=1.0, hi=3600.0),
        kp_per_s2=lp.get("kp_per_s2", "float", 4.0, lo=0.0, hi=100.0, lo_open=True),
        kv_per_s=lp.get("kv_per_s", "float", 3.0, lo=0.0, hi=100.0, lo_open=True),
    )
    lp.done()
    if profile.high_m < profile.low_m:
        raise ConfigError("leader_profile.high_m: must be >= leader_profile.low_m")

    ln = top.section("learner")
    learner = LearnerConfig(
        kind=ln.get("kind", "str", "rls", choices=("rls", "rls-paper", "qr-solver", "fixed")),
        mu=ln.get("mu", "float", 0.998, lo=0.0, hi=1.0, lo_open=True),
        warmup_samples=ln.get("warmup_samples", "int", 100, lo=1, hi=100000),
        min_samples_per_policy=ln.get("min_samples_per_policy", "int", 40, lo=1, hi=100000),
        window_samples=ln.get("window_samples", "int", 1000, lo=16, hi=100000),
        deadline_s=ln.get("deadline_s", "float", None, lo=0.0, hi=10.0, lo_open=True),
        exploration_u=ln.get("exploration_u", "float", 0.2, lo=0.0, hi=1.0),
        qr_batch_s=ln.get("qr_batch_s", "float", 5.0, lo=0.5, hi=600.0),
        inject_delay_ms=ln.get("inject_delay_ms", "float", 0.0, lo=0.0, hi=60000.0),
        max_consecutive_rejections=ln.get("max_consecutive_rejections", "int", 60, lo=1,
                                          hi=100000),
        trust_region=ln.get("trust_region", "float", 25.0, lo=0.0, hi=1e6, lo_open=True),
        reference_radius=ln.get("reference_radius", "float", 0.5, lo=0.0, hi=1e6,
                                lo_open=True),
        linear_features=ln.get("linear_features", "bool", True),
        exogenous=ln.get("exogenous", "bool", True),
        relearn_after_s=ln.get("relearn_after_s", "float", 10.0, lo=0.0, hi=86400.0),
        max_relearns=ln.get("max_relearns", "int", 3, lo=0, hi=1000),
        p_trust_region=ln.get("p_trust_region", "float", 10.0, lo=0.0, hi=1e9, lo_open=True),
        p_diverged_after=ln.get("p_diverged_after", "int", 3, lo=1, hi=1000),
        restart_after_rejections=ln.get("restart_after_rejections", "int", 10, lo=0,
                                        hi=100000),
        plant_change_mps2=ln.get("plant_change_mps2", "float", 0.3, lo=0.0, hi=100.0),
        plant_change_settle_s=ln.get("plant_change_settle_s", "float", 5.0, lo=0.5,
                                     hi=600.0),
    )
    ln.done()

    es = top.section("estimator")
    estimator = EstimatorConfig(
        actuator_lag_s=es.get("actuator_lag_s", "float", None, lo=0.0, hi=2.0),
        identify_s=es.get("identify_s", "float", 8.0, lo=1.0, hi=600.0),
        sensor_noise_p_m=es.get("sensor_noise_p_m", "float", 0.005, lo=1e-5, hi=10.0),
        sensor_noise_v_mps=es.get("sensor_noise_v_mps", "float", 0.01, lo=1e-5, hi=10.0),
        process_noise_v=es.get("process_noise_v", "float", 1e-5, lo=1e-9, hi=100.0),
        disturbance_noise=es.get("disturbance_noise", "float", 1e-5, lo=0.0, hi=100.0),
    )
    es.done()

    w = top.section("weights")
    Q = w.get("Q_diag", "float_list", (0.5, 5.0, 40.0, 20.0))
    R = w.get("R_diag", "float_list", (1.0,))
    Q_accel = w.get("Q_accel", "float", 0.5, lo=0.0, hi=1e6)
    w.done()
    if len(Q) != 4 or any(q < 0 for q in Q):
        raise ConfigError("weights.Q_diag: expected 4 non-negative numbers, found "
                          f"{_show(list(Q))}")
    if len(R) != 1 or R[0] <= 0:
        raise ConfigError(f"weights.R_diag: expected 1 positive number, found {_show(list(R))}")

    lm = top.section("limits")
    limits = Limits(
        accel_up_mps2=lm.get("accel_up_mps2", "float", 4.0, lo=0.1, hi=50.0),
        accel_down_mps2=lm.get("accel_down_mps2", "float", 4.0, lo=0.1, hi=9.8),
        horizontal_accel_mps2=lm.get("horizontal_accel_mps2", "float", 2.0, lo=0.0, hi=20.0),
        min_altitude_m=lm.get("min_altitude_m", "float", 0.5, lo=0.0, hi=1000.0),
        max_altitude_m=lm.get("max_altitude_m", "float", 30.0, lo=0.5, hi=10000.0),
        max_climb_mps=lm.get("max_climb_mps", "float", 2.0, lo=0.05, hi=50.0),
        max_descent_mps=lm.get("max_descent_mps", "float", 1.5, lo=0.05, hi=50.0),
        envelope_margin_m=lm.get("envelope_margin_m", "float", 0.5, lo=0.0, hi=100.0),
        start_altitude_m=lm.get("start_altitude_m", "float", 2.0, lo=0.3, hi=1000.0),
    )
    lm.done()
    if limits.min_altitude_m >= limits.max_altitude_m:
        raise ConfigError(f"limits.min_altitude_m: must be below limits.max_altitude_m "
                          f"({limits.min_altitude_m} >= {limits.max_altitude_m})")

    z = top.section("zenoh")
    zen = ZenohConfig(
        mode=z.get("mode", "str", "peer", choices=("peer", "client", "router")),
        connect=z.get("connect", "str_list", ()),
        listen=z.get("listen", "str_list", ()),
        multicast_scouting=z.get("multicast_scouting", "bool", False),
        gossip_scouting=z.get("gossip_scouting", "bool", True),
        lease_s=z.get("lease_s", "float", None, lo=0.1, hi=3600.0),
        reconnect_max_s=z.get("reconnect_max_s", "float", None, lo=0.1, hi=600.0),
        user_password_file=z.get("user_password_file", "str", None),
        tls_root_ca=z.get("tls_root_ca", "str", None),
        tls_cert=z.get("tls_cert", "str", None),
        tls_key=z.get("tls_key", "str", None),
        tls_mtls=z.get("tls_mtls", "bool", False),
        tls_verify_name=z.get("tls_verify_name", "bool", True),
        user_password_dictionary=z.get("user_password_dictionary", "str", None),
        acl=z.get("acl", "bool", False),
        acl_operators=tuple(_check("zenoh.acl_operators", o, "name")
                            for o in z.get("acl_operators", "str_list", ("operator",))),
    )
    z.done()
    _check_zenoh(zen)

    mv = top.section("mavlink")
    mav = MavlinkConfig(
        signing_key_file=mv.get("signing_key_file", "str", None),
        signing_link_id=mv.get("signing_link_id", "int", 0, lo=0, hi=255),
        require_signed_telemetry=mv.get("require_signed_telemetry", "bool", True),
    )
    mv.done()

    raw_agents = data.get("agents")
    top.used.add("agents")
    if not isinstance(raw_agents, list) or not raw_agents:
        raise ConfigError("agents: expected at least one [[agents]] table")
    agents: list[AgentConfig] = []
    for i, ra in enumerate(raw_agents):
        sa = _Section(f"agents[{i}]", ra)
        hn = sa.get("hold_north_m", "float", None, lo=-1e6, hi=1e6)
        he = sa.get("hold_east_m", "float", None, lo=-1e6, hi=1e6)
        agents.append(AgentConfig(
            id=sa.get("id", "name"),
            role=sa.get("role", "str", choices=("leader", "follower")),
            mavlink=sa.get("mavlink", "str"),
            sysid=sa.get("sysid", "int", lo=1, hi=255),
            offset_m=sa.get("offset_m", "float", 0.0, lo=-1000.0, hi=1000.0),
            neighbours=sa.get("neighbours", "str_list", ()),
            zenoh_listen=sa.get("zenoh_listen", "str_list", ()),
            zenoh_connect=sa.get("zenoh_connect", "str_list", ()),
            hold_north_m=hn,
            hold_east_m=he,
            signing_key_file=sa.get("signing_key_file", "str", None),
        ))
        sa.done()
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

    tp = top.section("topology")
    kind = tp.get("kind", "str", "static", choices=("static", "switching"))
    preset = tp.get("preset", "str", "custom", choices=("paper", "custom"))
    gain = tp.get("observer_gain", "float", 5.0, lo=0.0, hi=1000.0, lo_open=True)
    dwell = tp.get("dwell_s", "float", 0.5, lo=0.01, hi=3600.0)
    phases: list[Phase] = []
    raw_phases = tp.data.get("phases", [])
    tp.used.add("phases")
    tp.done()
    if kind == "switching":
        if preset == "paper":
            fl = [a.id for a in agents if a.role == "follower"]
            if len(fl) != 2:
                raise ConfigError("topology.preset: 'paper' (T1/T2) needs exactly 2 followers, "
                                  f"found {len(fl)}; give explicit [[topology.phases]]")
            lead = leaders[0].id
            phases = [Phase(dwell, ((fl[0], lead),)), Phase(dwell, ((fl[1], lead),))]
        else:
            if not isinstance(raw_phases, list) or not raw_phases:
                raise ConfigError("topology.phases: a switching topology needs at least one "
                                  "[[topology.phases]] (or preset = 'paper')")
            for j, rp in enumerate(raw_phases):
                ps = _Section(f"topology.phases[{j}]", rp)
                d = ps.get("dwell_s", "float", lo=0.01, hi=3600.0)
                ed = ps.data.get("edges")
                ps.used.add("edges")
                ps.done()
                if not isinstance(ed, list) or not all(
                        isinstance(e, list) and len(e) == 2 and all(isinstance(s, str) for s in e)
                        for e in ed):
                    raise ConfigError(f"topology.phases[{j}].edges: expected a list of "
                                      "[listener, talker] pairs")
                phases.append(Phase(d, tuple((e[0], e[1]) for e in ed)))
        for j, ph in enumerate(phases):
            for li, ta in ph.edges:
                for who in (li, ta):
                    if who not in ids:
                        raise ConfigError(f"topology.phases[{j}].edges: unknown agent {_show(who)}")
                if li == leaders[0].id:
                    raise ConfigError(f"topology.phases[{j}].edges: the leader listens to no one")
    else:
        for i, a in enumerate(agents):
            for nb in a.neighbours:
                if nb not in ids or nb == a.id:
                    raise ConfigError(f"agents[{i}].neighbours: unknown agent {_show(nb)}")
            if a.role == "leader" and a.neighbours:
                raise ConfigError(f"agents[{i}].neighbours: the leader listens to no one")
    topology = TopologyConfig(kind=kind, preset=preset, phases=tuple(phases),
                              observer_gain=gain)
    top.done()
    _check_paths_to_leader(agents, topology)
    _check_formation_altitudes(agents, limits, profile)
    _check_distinct_endpoints(agents)
    return SwarmConfig(name=name, agents=tuple(agents), topology=topology,
                       leader_profile=profile, learner=learner, estimator=estimator,
                       limits=limits, zenoh=zen, mavlink=mav,
                       timing=timing, failsafe=failsafe, problem=problem, Q_diag=Q, R_diag=R,
                       Q_accel=Q_accel,
                       state_dir=state_dir, source=source)


def _check_paths_to_leader(agents: list[AgentConfig], topology: TopologyConfig) -> None:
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


def _check_formation_altitudes(agents: list[AgentConfig], limits: Limits,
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


def _check_distinct_endpoints(agents: list[AgentConfig]) -> None:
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
    return parse(data, str(p))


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
