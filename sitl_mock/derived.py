"""What the vehicle takes from its parameters: airframe, sensors, limits, loop gains.

Pure: :func:`derive` reads a :class:`ParamStore` and clamps each value to what the loops can
fly with; the vehicle re-derives whenever the store's version changes (a PARAM_SET, a fault
switched on) and hands the gains to its controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock import physics
from sitl_mock.control import Limits
from sitl_mock.params import ParamStore
from sitl_mock.vertical import VerticalGains


@dataclass
class Derived:
    phys: physics.PhysicsParams
    sensor: physics.SensorParams
    limits: Limits
    nominal_mass_kg: float
    z_auto: tuple[float, float, float]
    """Vertical shaping limits of the auto modes: WPNAV_SPEED_DN, _UP [m/s], WPNAV_ACCEL_Z."""
    z_pilot: tuple[float, float, float]
    """... and of the pilot modes: PILOT_SPEED_DN (or _UP), PILOT_SPEED_UP, PILOT_ACCEL_Z."""
    spin: tuple[float, float, float, float]
    """MOT_SPIN_MIN, MOT_SPIN_MAX, MOT_THST_EXPO, MOT_SPIN_ARM."""
    pos_xy_p: float
    """PSC_POSXY_P."""
    vel_xy_p: float
    """PSC_VELXY_P."""
    vertical: VerticalGains
    hover_param: float
    """MOT_THST_HOVER as stored (the vehicle's live, learned value may differ)."""
    version: int = -1

    @property
    def pilot_up_m_s(self) -> float:
        return self.z_pilot[1]

    @property
    def pilot_dn_m_s(self) -> float:
        return self.z_pilot[0]


def _physics(p: ParamStore) -> physics.PhysicsParams:
    m0 = p.get("SIM_MASS_KG")
    mass = max(m0 * (1.0 + p.get("SIM_MASS_PCT") / 100.0), 1e-3)
    wdir = math.radians(p.get("SIM_WIND_DIR"))
    wspd = p.get("SIM_WIND_SPD")
    # the wind blows *from* SIM_WIND_DIR, so the air moves towards the opposite bearing
    wind = (-wspd * math.cos(wdir), -wspd * math.sin(wdir), 0.0)
    return physics.PhysicsParams(
        mass_kg=mass,
        k_f=max(p.get("SIM_KF"), 1e-12),
        rpm_max=max(p.get("SIM_RPM_MAX"), 1.0),
        thrust_tau_s=max(p.get("SIM_ACT_TAU"), 0.0),
        attitude_tau_s=max(p.get("SIM_ATT_TAU"), 0.0),
        drag_lin_n_per_m_s=max(p.get("SIM_DRAG_LIN"), 0.0),
        drag_quad_n_per_m2_s2=max(p.get("SIM_DRAG_QUAD"), 0.0),
        wind_steady_ned_m_s=wind,
        gust_max_m_s=max(p.get("SIM_WIND_GUST"), 0.0),
        gust_tc_s=max(p.get("SIM_WIND_TC"), 0.01),
    )


def _vertical_gains(p: ParamStore) -> VerticalGains:
    return VerticalGains(
        pos_p=max(p.get("PSC_POSZ_P"), 0.0),
        vel_p=p.get("PSC_VELZ_P"),
        vel_i=p.get("PSC_VELZ_I"),
        vel_d=p.get("PSC_VELZ_D"),
        vel_ff=p.get("PSC_VELZ_FF"),
        vel_imax_cm_s2=p.get("PSC_VELZ_IMAX"),
        vel_flte_hz=p.get("PSC_VELZ_FLTE"),
        vel_fltd_hz=p.get("PSC_VELZ_FLTD"),
        acc_p=p.get("PSC_ACCZ_P"),
        acc_i=p.get("PSC_ACCZ_I"),
        acc_d=p.get("PSC_ACCZ_D"),
        acc_ff=p.get("PSC_ACCZ_FF"),
        acc_imax=p.get("PSC_ACCZ_IMAX"),
        acc_fltt_hz=p.get("PSC_ACCZ_FLTT"),
        acc_flte_hz=p.get("PSC_ACCZ_FLTE"),
        acc_fltd_hz=p.get("PSC_ACCZ_FLTD"),
        acc_pdmx=p.get("PSC_ACCZ_PDMX"),
        jerk_max_m_s3=max(p.get("PSC_JERK_Z"), 0.1),
    )


def derive(p: ParamStore) -> Derived:
    sensor = physics.SensorParams(
        pos_noise_m=max(p.get("SIM_POS_NOISE"), 0.0),
        vel_noise_m_s=max(p.get("SIM_VEL_NOISE"), 0.0),
        bias_up_m=p.get("SIM_BIAS_Z"),
    )
    up = p.get("PILOT_SPEED_UP") / 100.0
    dn = p.get("PILOT_SPEED_DN") / 100.0 or up
    limits = Limits(
        speed_xy_m_s=max(p.get("WPNAV_SPEED") / 100.0, 0.1),
        speed_up_m_s=max(p.get("WPNAV_SPEED_UP") / 100.0, 0.1),
        speed_dn_m_s=max(p.get("WPNAV_SPEED_DN") / 100.0, 0.1),
        accel_xy_m_s2=max(p.get("WPNAV_ACCEL") / 100.0, 0.1),
        accel_z_m_s2=max(p.get("WPNAV_ACCEL_Z") / 100.0, 0.5),
        angle_max_rad=math.radians(min(max(p.get("ANGLE_MAX") / 100.0, 10.0), 80.0)),
    )
    z_auto = (limits.speed_dn_m_s, limits.speed_up_m_s, limits.accel_z_m_s2)
    z_pilot = (max(dn, 0.1), max(up, 0.1), max(p.get("PILOT_ACCEL_Z") / 100.0, 0.5))
    spin_min = min(max(p.get("MOT_SPIN_MIN"), 0.0), 0.9)
    spin_max = min(max(p.get("MOT_SPIN_MAX"), spin_min + 0.05), 1.0)
    spin = (spin_min, spin_max, p.get("MOT_THST_EXPO"), max(p.get("MOT_SPIN_ARM"), 0.0))
    return Derived(
        phys=_physics(p),
        sensor=sensor,
        limits=limits,
        nominal_mass_kg=max(p.get("SIM_MASS_KG"), 1e-3),
        z_auto=z_auto,
        z_pilot=z_pilot,
        spin=spin,
        pos_xy_p=p.get("PSC_POSXY_P"),
        vel_xy_p=p.get("PSC_VELXY_P"),
        vertical=_vertical_gains(p),
        hover_param=p.get("MOT_THST_HOVER"),
        version=p.version,
    )
