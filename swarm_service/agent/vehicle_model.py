"""The model of the vehicle the follower flies on, and how it is kept true in flight (pure).

The nominal model starts on the configured (or initial) actuator lag; the lag identifier
replaces it with the vehicle's own once its window is full, and the payload-change monitor
re-identifies the input gain and disturbance when the vehicle changes.  Each change re-bases
the Riccati references the learner is judged against.  What it has to say goes to a
:class:`Sink` (run-log records, progress lines, commands for the learner worker); nothing
here writes, sleeps or reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_service.agent.controller import FollowerController, FollowerOutput, VerticalState
from swarm_service.agent.design import build_plant_monitor
from swarm_service.agent.learning import Freeze, LearnerCommand, Rebase, Relearn
from swarm_service.agent.problem import build_problem, model_with_input_gain, nominal_lag_s
from swarm_service.config import SwarmConfig
from swarm_service.control.guard import GuardLimits
from swarm_service.control.lag_id import LagIdentifier
from swarm_service.control.linalg import Array
from swarm_service.control.plant_change import ChangeDetected, PlantChangeMonitor, PlantIdentified
from swarm_service.control.riccati import dare


@dataclass
class Sink:
    """What one tick (or one set-up step) has to say, in order."""

    log: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    """Run-log records ``(kind, fields)``."""
    progress: list[str] = field(default_factory=list)
    """Console lines."""
    learner: list[LearnerCommand] = field(default_factory=list)
    """Commands for the learner worker, performed before this tick's sample is submitted."""

    def write(self, kind: str, **fields: Any) -> None:
        self.log.append((kind, fields))

    def say(self, line: str) -> None:
        self.progress.append(line)


class VehicleModel:
    """The regulation problem flown on now, its references and how they are re-identified."""

    def __init__(self, cfg: SwarmConfig, agent_id: str) -> None:
        self.cfg = cfg
        self.agent_id = agent_id
        self.pr = build_problem(cfg)
        nominal = dare(*self.pr.discrete, self.pr.Qd, self.pr.Rd, method="doubling")
        self.K_star, self.P_star = nominal.K, nominal.P
        self.guard_model = self.pr.discrete
        """The model candidates are judged against (re-based when the vehicle changes)."""
        self.plant: tuple[float, float] = (1.0, 0.0)
        """(input gain β, disturbance d) of the vehicle as identified; (1, 0) = nominal.
        One tuple, swapped whole: the learner worker's save reads it."""
        self.lag_s = nominal_lag_s(cfg)
        """The lag of the nominal model flown on now [s]."""
        self.lag_source = "config" if cfg.estimator.actuator_lag_s is not None else "initial"
        self.lag_id: LagIdentifier | None = None
        self._lag_id_start_t: float | None = None
        self.monitor: PlantChangeMonitor | None = None
        self.learning = False
        """Whether a learner worker runs (its references follow the model)."""
        self.learner_nz = -1
        """The learner's ``[ξ; u]`` size (a relearn centre of another size is not used)."""

    def guard_limits(self) -> GuardLimits:
        lc = self.cfg.learner
        return GuardLimits(trust_region=lc.trust_region, reference_K=self.K_star,
                           reference_radius=lc.reference_radius)

    def set_lag(self, tau_s: float, source: str, follower: FollowerController | None,
                sink: Sink, t: float = 0.0) -> None:
        """Fly on the nominal model with lag ``tau_s`` from now on: the filter (started at
        the old one's estimate), the Riccati reference, the guard's model and the payload
        monitor are rebuilt on it; the gain flown is kept (``K0`` is stabilising over the
        whole lag range, and a learned gain was learned on this vehicle)."""
        from swarm_service.agent.design import build_estimator

        cfg = self.cfg
        self.lag_s, self.lag_source = tau_s, source
        self.pr = build_problem(cfg, tau_s)
        nominal = dare(*self.pr.discrete, self.pr.Qd, self.pr.Rd, method="doubling")
        self.K_star, self.P_star = nominal.K, nominal.P
        self.guard_model = self.pr.discrete
        if follower is not None:
            est = build_estimator(cfg, self.pr)
            follower.set_problem(self.pr, est)
            if self.learning:
                self.monitor = build_plant_monitor(cfg, self.pr, est)
                if self.monitor is not None:
                    self.monitor.restart(t)
        beta = self.plant[0]
        if beta != 1.0 or self.learning:
            self.rebase(beta, sink)

    def rebase(self, beta: float, sink: Sink) -> None:
        """The Riccati gain and value of the vehicle with input gain ``β``: the guard's
        model and the references the learner is judged against from now on."""
        pm = model_with_input_gain(self.pr, beta)
        ref = dare(*pm.discrete, pm.Qd, pm.Rd, method="doubling")
        self.K_star, self.P_star = ref.K, ref.P
        self.guard_model = pm.discrete
        if self.learning:
            sink.learner.append(Rebase(*pm.discrete, self.guard_limits(), self.P_star))

    def identify_lag(self, t: float, a_sent: float, meas: VerticalState, regular: bool,
                     follower: FollowerController, sink: Sink) -> None:
        """Feed the lag identifier one tick; when its window is full, fly on what it found."""
        lid = self.lag_id
        if lid is None:
            return
        if not regular:
            lid.gap()
            return
        if self._lag_id_start_t is None:
            self._lag_id_start_t = t
        lid.feed(a_sent, meas.climb_rate_mps)
        window = self.cfg.estimator.identify_s
        if t - self._lag_id_start_t < window:
            return
        est = lid.estimate()
        if est is None:
            if t - self._lag_id_start_t > 4 * window:
                self.lag_id = None  # no excitation to identify from: keep the initial lag
                self.lag_source = "initial (not identifiable)"
                sink.write("lag_identified", tau_s=self.lag_s, fitted=False)
            return
        self.lag_id = None
        self.set_lag(est.tau_s, "identified", follower, sink, t)
        sink.write("lag_identified", tau_s=est.tau_s, fitted=True,
                   input_gain=est.input_gain, disturbance_mps2=est.disturbance_mps2,
                   residual_rms_mps=est.residual_rms_mps, samples=est.samples,
                   candidates_s=lid.candidates.tolist(), residuals_mps=list(est.residuals_mps),
                   K_ref=self.K_star.ravel().tolist())
        sink.say(f"{self.agent_id}: vertical response identified: lag {est.tau_s:g} s "
                 f"(input gain {est.input_gain:.2f}, {est.samples} samples); learning "
                 "starts on this model")

    def watch_plant(self, t: float, out: FollowerOutput, meas: VerticalState, regular: bool,
                    follower: FollowerController, sink: Sink) -> None:
        """Feed the payload-change monitor one tick and act on what it says."""
        mon, est = self.monitor, follower.estimator
        if mon is None or est is None or est.x is None or not self.learning:
            return
        if not regular:
            mon.gap()
            return
        z = (np.concatenate([out.sample[0], out.sample[1]]) if out.sample is not None
             else None)
        ev = mon.feed(t, est.disturbance, float(est.x[2]), out.u, meas.climb_rate_mps, z)
        if isinstance(ev, ChangeDetected):
            sink.learner.append(Freeze("plant_change", t))
            sink.write("plant_change", disturbance_mps2=ev.disturbance_mps2,
                       reference_mps2=ev.reference_mps2)
            sink.say(f"{self.agent_id}: the vehicle changed (disturbance "
                     f"{ev.reference_mps2:+.2f} -> {ev.disturbance_mps2:+.2f} m/s²); "
                     "learning frozen while it is identified")
        elif isinstance(ev, PlantIdentified):
            self._identified(ev, follower, sink)

    def _identified(self, ev: PlantIdentified, follower: FollowerController,
                    sink: Sink) -> None:
        est = follower.estimator
        if ev.fitted and est is not None:
            est.set_model(ev.input_gain, ev.disturbance_mps2)
            self.plant = (ev.input_gain, ev.disturbance_mps2)
            self.rebase(ev.input_gain, sink)
        centre: Array | None = ev.centre if ev.centre.shape == (self.learner_nz,) else None
        sink.learner.append(Relearn(centre))
        sink.write("plant_identified", input_gain=ev.input_gain,
                   disturbance_mps2=ev.disturbance_mps2, samples=ev.samples,
                   fitted=ev.fitted, K_ref=self.K_star.ravel().tolist(),
                   centre=ev.centre.tolist())
        sink.say(f"{self.agent_id}: vehicle identified: input gain {ev.input_gain:.3f}, "
                 f"disturbance {ev.disturbance_mps2:+.2f} m/s² ({ev.samples} samples"
                 f"{'' if ev.fitted else ', not fitted: model kept'}); learning "
                 "restarted, centred on the new operating point")

    def fields(self) -> dict[str, Any]:
        return {"lag_s": self.lag_s, "lag_source": self.lag_source}


def usable_stored_model(model: object) -> tuple[tuple[float, float] | None, float | None]:
    """The (β, d) and lag of a stored ``estimator`` record, each None when unusable."""
    if not isinstance(model, dict):
        return None, None
    beta = float(model.get("input_gain", 1.0))
    dist = float(model.get("disturbance_mps2", 0.0))
    plant = ((beta, dist) if math.isfinite(beta) and 0.5 <= beta <= 2.0 and math.isfinite(dist)
             else None)
    lag = model.get("actuator_lag_s")
    tau = float(lag) if isinstance(lag, (int, float)) and 0.01 <= lag <= 2.0 else None
    return plant, tau
