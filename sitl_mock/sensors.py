"""What the autopilot measures of its airframe: the IMU's vertical acceleration, and the EKF's
view of the state that telemetry reports (noise, bias, SIM_TELEM_FRZ), not the truth.

The sensor noise has its own random generator, so that asking for telemetry more or less often
never changes the flight (the physics draws from another one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from sitl_mock import physics
from sitl_mock.derived import Derived
from sitl_mock.setpoints import Vec3
from sitl_mock.shaping import LowPass2p


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What the vehicle reports: the EKF's view (with noise, bias and freeze), not the truth."""

    time_boot_ms: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_frac: float
    rpm: float


class Sensors:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.accel_up_m_s2 = 0.0
        """Vertical acceleration as the IMU measures it after INS_ACCEL_FILTER [m/s², up]."""
        self._accel_filter: LowPass2p | None = None
        self._frozen: Telemetry | None = None
        self._cache: tuple[float, Telemetry] | None = None

    def measure_accel(self, state: physics.State, cutoff_hz: float, dt: float) -> None:
        """The IMU's vertical acceleration (gravity removed) after INS_ACCEL_FILTER's
        second-order low-pass, as AC_PosControl::get_measured_accel_U_mss reads it."""
        f = self._accel_filter
        if f is None or abs(f.sample_hz - 1.0 / dt) > 1e-6 or f.cutoff_hz != cutoff_hz:
            f = self._accel_filter = LowPass2p(1.0 / dt, cutoff_hz)
            f.reset(-state.accel_ned_m_s2[2])
        self.accel_up_m_s2 = f.apply(-state.accel_ned_m_s2[2])

    def report(
        self, time_s: float, s: physics.State, derived: Callable[[], Derived], freeze: bool
    ) -> Telemetry:
        """The reported state at ``time_s``: one sensor sample per step, shared by every
        message; constant values (but live time) while ``freeze``. ``derived`` is asked only
        for a new sample: re-deriving after a parameter change retunes the loops, and that
        must happen when it would without telemetry (at the next step) or with it."""
        ms = int(time_s * 1000.0)
        if freeze and self._frozen is not None:
            return replace(self._frozen, time_boot_ms=ms)
        if self._cache is not None and self._cache[0] == time_s:
            tm = self._cache[1]
        else:
            d = derived()
            pos, vel = physics.measure(s, d.sensor, self.rng)
            tm = Telemetry(
                time_boot_ms=ms,
                pos_ned_m=pos,
                vel_ned_m_s=vel,
                roll_rad=s.roll_rad,
                pitch_rad=s.pitch_rad,
                yaw_rad=s.yaw_rad,
                thrust_frac=s.thrust_n / d.phys.thrust_max_n,
                rpm=physics.omega_from_thrust(s.thrust_n, d.phys.k_f) / physics.RPM_TO_RAD_S,
            )
            self._cache = (time_s, tm)
        self._frozen = tm if freeze else None
        return tm
