"""Learner scheduling with a deadline and fallback (the paper's "dynamic system critical time").

The control tick never waits for the learner: it submits ``(ξ_k, u_k, ξ̃_{k+1})`` to a worker
thread and, on later ticks, collects what the worker finished.  Every learner step has a
budget (``deadline_s``) measured from the submission; a step that finishes later is a
*deadline miss* and any gain it proposed is rejected as ``late``.  Other candidates go through
:func:`~swarm_service.control.guard.check_candidate`; the tick swaps the gain only for an
accepted one and otherwise keeps flying the previous gain.  Decisions go back to the worker,
which applies them to the learner before its next step and persists accepted gains.

The learner is *frozen* (no more samples; the last accepted gain stays) and says why when it
diverges: after ``max_consecutive_rejections`` rejections in a row
(``frozen_reason = "rejections"``), at once when a candidate's value kernel ``P`` is
non-finite, or when ``p_diverged_after`` candidates in a row have a ``P`` outside the trust
region around the Riccati ``P*`` of the model (``‖P − P*‖_F > p_trust_region · ‖P*‖_F``;
``frozen_reason = "p_diverged"``).  One such candidate is only rejected: a fresh critic's
first candidate often is one.

A plant that changed under the learner (a payload dropped, a motor aged) makes old and new
data disagree, and the critic diverges.  So a freeze is not forever: after
``relearn_after_s`` the critic is started afresh around the gain in use (the old data are
forgotten) and learning resumes; after ``max_relearns`` restarts without an accepted update
in between, the freeze stays.  The agent also freezes the learner itself
(:meth:`LearnerWorker.freeze`, ``"plant_change"``) when it sees the vehicle change, and
restarts it (:meth:`LearnerWorker.relearn`) once the new vehicle is identified, with the
guard's model and references re-based on it (:meth:`LearnerWorker.rebase`).

The worker thread never dies silently.  A failing ``on_accepted`` (the gain store on a full or
read-only disk) is a *save error*: the accepted gain is in use and in memory, learning goes on,
the failure is counted (``save_errors``) and reported once per streak (:meth:`take_notices`),
and the save is retried every ``save_retry_s`` and once more at close.  Any other exception in
the worker (the learner or the guard raising) is a *learner error*: learning freezes for good
(``frozen_reason = "learner_error"``, ``error`` says what; no relearn unfreezes it) and the last
accepted gain flies on.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from swarm_service.bus.codec import GainEvent
from swarm_service.control.guard import GuardLimits, RejectReason, check_candidate
from swarm_service.control.hdp import Candidate
from swarm_service.control.linalg import Array

Clock = Callable[[], float]

__all__ = ["GainEvent", "Learner", "LearnerWorker"]


class Learner(Protocol):
    kind: str
    K: Array

    def observe(self, xi: Array, u: Array, xi_next: Array) -> Candidate | None: ...

    def accept(self, c: Candidate) -> None: ...

    def reject(self, c: Candidate) -> None: ...


@dataclass(frozen=True)
class StepResult:
    candidate: Candidate | None
    reason: RejectReason | None
    """Guard verdict computed in the worker (None = passes)."""
    submitted_s: float
    finished_s: float

    @property
    def elapsed_s(self) -> float:
        return self.finished_s - self.submitted_s


@dataclass
class LearnerCounters:
    steps: int = 0
    deadline_misses: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    dropped_samples: int = 0
    """Samples not learned from because the worker was behind (queue full)."""
    consecutive_rejections: int = 0
    frozen: bool = False
    frozen_reason: str = ""
    """"rejections", "p_diverged" or "plant_change" once frozen."""
    p_diverged_in_row: int = 0
    critic_rejections: int = 0
    """Rejections in a row from the current critic (a fresh critic starts at 0)."""
    critic_restarts: int = 0
    """Fresh critics started because one proposed nothing usable for too long."""
    frozen_at_s: float | None = None
    relearns: int = 0
    """Critic restarts after a freeze (reset by an accepted update)."""
    relearns_total: int = 0
    saves: int = 0
    """Accepted gains persisted by ``on_accepted`` (retries included)."""
    save_errors: int = 0
    """``on_accepted`` calls that failed (telemetry: gain_save_errors)."""
    save_pending: bool = False
    """The newest accepted gain is not saved yet (retried every ``save_retry_s``)."""
    last_save_error: str = ""
    error: str = ""
    """An unexpected exception in the worker, ``"Type: message"``; learning is frozen."""


@dataclass(frozen=True)
class Notice:
    """Something the worker thread wants said once (a run-log record and a progress line)."""

    kind: str
    """"gain_save_failed" or "gain_saved"."""
    message: str
    fields: dict[str, Any]


@dataclass(frozen=True)
class Freeze:
    """Stop learning now (:meth:`LearnerWorker.freeze`)."""

    why: str
    t_s: float


@dataclass(frozen=True)
class Relearn:
    """Unfreeze with a fresh critic (:meth:`LearnerWorker.relearn`)."""

    centre: Array | None


@dataclass(frozen=True)
class Rebase:
    """Judge candidates against another model (:meth:`LearnerWorker.rebase`)."""

    Ad: Array
    Bd: Array
    limits: GuardLimits
    reference_P: Array | None


LearnerCommand = Freeze | Relearn | Rebase
"""What the pure tick asks of the learner worker; the shell performs it."""


@dataclass(frozen=True)
class LearnerResults:
    """What the learner worker said at the end of the previous tick (the tick's input)."""

    events: tuple[GainEvent, ...] = ()
    notices: tuple[Notice, ...] = ()
    counters: LearnerCounters = field(default_factory=lambda: LearnerCounters())
    snapshot: dict[str, Any] = field(default_factory=dict)


class LearnerWorker:
    """Runs a learner in its own thread under a deadline (context manager)."""

    def __init__(self, learner: Learner, Ad: Array, Bd: Array, limits: GuardLimits,
                 deadline_s: float, clock: Clock, max_consecutive_rejections: int = 25,
                 inject_delay_s: float = 0.0, on_accepted: Callable[[Learner], None] | None = None,
                 queue_size: int = 4, sleep: Callable[[float], None] = time.sleep,
                 reference_P: Array | None = None, p_trust_region: float = 10.0,
                 relearn_after_s: float | None = 10.0, max_relearns: int = 3,
                 p_diverged_after: int = 3, restart_after_rejections: int = 0,
                 save_retry_s: float = 5.0) -> None:
        self.learner = learner
        self._guard = (Ad, Bd, limits)
        """The guard's model and limits, swapped as one tuple (read by the worker thread)."""
        self.deadline_s = deadline_s
        self.clock = clock
        self.inject_delay_s = inject_delay_s
        self.max_rej = max_consecutive_rejections
        self.on_accepted = on_accepted
        self._sleep = sleep
        self.reference_P = None if reference_P is None else np.array(reference_P)
        self.p_trust_region = p_trust_region
        self.relearn_after_s = relearn_after_s
        self.max_relearns = max_relearns
        self.p_diverged_after = max(1, p_diverged_after)
        self.restart_after_rejections = max(0, restart_after_rejections)
        self.K = np.array(learner.K)
        self.counters = LearnerCounters()
        self._in: queue.Queue[tuple[Array, Array, Array, float] | None] = queue.Queue(queue_size)
        self._out: queue.Queue[StepResult] = queue.Queue()
        self._decisions: queue.Queue[tuple[Candidate | None, bool, Array | None]] = \
            queue.Queue()
        """``(candidate, accepted, _)``; ``(None, _, centre)`` asks for a fresh critic (its
        cost centred on ``centre`` when given)."""
        self._thread = threading.Thread(target=self._run, name="learner", daemon=True)
        self.error: BaseException | None = None
        """The exception that stopped the worker thread (read by :meth:`poll`)."""
        self.save_retry_s = save_retry_s
        self._last_save_try_s = -float("inf")
        self._notices: deque[Notice] = deque(maxlen=16)

    def __enter__(self) -> LearnerWorker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout_s: float = 2.0) -> None:
        try:
            self._in.put_nowait(None)
        except queue.Full:
            try:
                self._in.get_nowait()
                self._in.put_nowait(None)
            except (queue.Empty, queue.Full):
                pass
        self._thread.join(timeout_s)

    def submit(self, xi: Array, u: Array, xi_next: Array) -> None:
        """Hand a sample to the worker; never blocks (drops the oldest when behind)."""
        if self.counters.frozen:
            return
        item = (xi, u, xi_next, self.clock())
        try:
            self._in.put_nowait(item)
        except queue.Full:
            try:
                self._in.get_nowait()
                self.counters.dropped_samples += 1
            except queue.Empty:
                pass
            try:
                self._in.put_nowait(item)
            except queue.Full:
                self.counters.dropped_samples += 1

    @property
    def Ad(self) -> Array:
        return self._guard[0]

    @property
    def Bd(self) -> Array:
        return self._guard[1]

    @property
    def limits(self) -> GuardLimits:
        return self._guard[2]

    def _apply_decisions(self) -> None:
        while True:
            try:
                c, ok, centre = self._decisions.get_nowait()
            except queue.Empty:
                return
            if c is None:
                reset = getattr(self.learner, "reset", None)
                if reset is not None:
                    if centre is not None:
                        reset(centre)
                    else:
                        reset()
                continue
            if ok:
                self.learner.accept(c)
                self._save()
            else:
                self.learner.reject(c)

    def _save(self) -> None:
        """Persist the learner's accepted state through ``on_accepted``; a failure is a save
        error (counted, said once per streak, retried), never the end of learning."""
        if self.on_accepted is None:
            return
        cn = self.counters
        self._last_save_try_s = self.clock()
        try:
            self.on_accepted(self.learner)
        except Exception as e:  # a full or read-only disk: the gain flies on from memory
            cn.save_errors += 1
            cn.last_save_error = f"{type(e).__name__}: {e}"
            if not cn.save_pending:
                cn.save_pending = True
                self._notices.append(Notice(
                    "gain_save_failed",
                    f"the accepted gain could not be saved ({cn.last_save_error}); flying and "
                    f"learning on with it in memory, retrying every {self.save_retry_s:g} s",
                    {"error": cn.last_save_error, "save_errors": cn.save_errors}))
            return
        cn.saves += 1
        if cn.save_pending:
            cn.save_pending = False
            self._notices.append(Notice(
                "gain_saved", f"the accepted gain is saved again (after {cn.save_errors} "
                "failed saves in all)", {"save_errors": cn.save_errors}))

    def _retry_save(self) -> None:
        if (self.counters.save_pending
                and self.clock() - self._last_save_try_s >= self.save_retry_s):
            self._save()

    def take_notices(self) -> list[Notice]:
        """What the worker thread has to say since the last call (called by the tick)."""
        out: list[Notice] = []
        while self._notices:
            out.append(self._notices.popleft())
        return out

    def _run(self) -> None:
        try:
            while True:
                try:  # while a save is pending, wake up to retry it even without samples
                    item = self._in.get(
                        timeout=self.save_retry_s if self.counters.save_pending else None)
                except queue.Empty:
                    self._retry_save()
                    continue
                self._apply_decisions()
                if item is None:
                    if self.counters.save_pending:
                        self._save()  # a clean stop: one more try
                    return
                self._retry_save()
                self._out.put(self.step(item))
        except BaseException as e:  # the tick freezes learning on it; the controller flies on
            self.error = e

    def step(self, item: tuple[Array, Array, Array, float]) -> StepResult:
        """One learner step on a submitted sample: observe it, and judge a candidate it
        yields against the guard (what the worker thread does per sample; a simulation on
        its own clock calls it in line)."""
        xi, u, xi_next, t_sub = item
        if self.inject_delay_s > 0:
            self._sleep(self.inject_delay_s)
        c = self.learner.observe(xi, u, xi_next)
        reason: RejectReason | None = None
        if c is not None:
            Ad, Bd, limits = self._guard
            reason = check_candidate(c.K, c.P, self.K, Ad, Bd, limits)
        return StepResult(c, reason, t_sub, self._finished_s(t_sub, c))

    def _finished_s(self, submitted_s: float, c: Candidate | None) -> float:
        """When the step finished: now, on the worker's clock."""
        return self.clock()

    def poll(self, now_s: float) -> list[GainEvent]:
        """Collect finished steps; returns the gain events (accepted/rejected) they produced.

        Called from the control tick; cheap when nothing finished.
        """
        events: list[GainEvent] = []
        if self.error is not None and not self.counters.error:
            err = self.error
            self.counters.error = f"{type(err).__name__}: {err}"[:200]
            self.freeze("learner_error", now_s)
        self._maybe_relearn(now_s)
        while True:
            try:
                r = self._out.get_nowait()
            except queue.Empty:
                break
            ev = self._judge(r, now_s)
            if ev is not None:
                events.append(ev)
        return events

    def _judge(self, r: StepResult, now_s: float) -> GainEvent | None:
        """Decide on one finished step: its gain event, or None (nothing to decide)."""
        cn = self.counters
        cn.steps += 1
        late = r.elapsed_s > self.deadline_s
        if late:
            cn.deadline_misses += 1
        c = r.candidate
        if c is None or cn.frozen:
            return None  # nothing proposed, or finished after a freeze: not applied
        reason = self._reason(c, "late" if late else r.reason, now_s)
        old = self.K
        if reason is None:
            self.K = np.array(c.K)
            cn.accepted += 1
            cn.consecutive_rejections = 0
            cn.critic_rejections = 0
            cn.relearns = 0
        else:
            cn.rejected[reason] = cn.rejected.get(reason, 0) + 1
            cn.consecutive_rejections += 1
            cn.critic_rejections += 1
            if cn.consecutive_rejections >= self.max_rej:
                self._freeze("rejections", now_s)
        self._decisions.put((c, reason is None, None))
        if reason is not None:
            self._maybe_restart_critic()
        return GainEvent(
            accepted=reason is None, reason=reason or "accepted",
            k_old=tuple(float(v) for v in old.ravel()),
            k_new=tuple(float(v) for v in c.K.ravel()),
            theta=tuple(float(v) for v in c.theta),
            p_diag=tuple(float(v) for v in np.diag(c.P)),
            compute_time_s=r.elapsed_s, t_s=now_s, samples=c.samples)

    def _reason(self, c: Candidate, reason: str | None, now_s: float) -> str | None:
        """Why ``c`` is rejected (None: accepted), with the critic's divergence judged."""
        cn = self.counters
        if self._p_diverged(c.P):
            finite = bool(np.all(np.isfinite(c.P)))
            if reason is None:
                reason = "trust_region" if finite else "non_finite"
            cn.p_diverged_in_row += 1
            if cn.p_diverged_in_row >= self.p_diverged_after or not finite:
                self._freeze("p_diverged", now_s)  # a non-finite critic is broken now
        else:
            cn.p_diverged_in_row = 0
        return reason

    def _maybe_restart_critic(self) -> None:
        cn = self.counters
        if (not cn.frozen and self.restart_after_rejections
                and cn.critic_rejections >= self.restart_after_rejections
                and cn.relearns < self.max_relearns
                and hasattr(self.learner, "reset")):
            # a critic that has proposed nothing usable for this long is biased (its
            # early data were a transient: take-off, the first approach to formation);
            # start afresh from today's data, flying on the same gain meanwhile
            self._decisions.put((None, False, None))
            cn.relearns += 1
            cn.relearns_total += 1
            cn.critic_restarts += 1
            cn.critic_rejections = 0
            cn.p_diverged_in_row = 0

    def _p_diverged(self, P: Array) -> bool:
        if not np.all(np.isfinite(P)):
            return True
        ref = self.reference_P
        if ref is None or ref.shape != np.shape(P):
            return False
        return bool(np.linalg.norm(P - ref) > self.p_trust_region * np.linalg.norm(ref))

    def _maybe_relearn(self, now_s: float) -> None:
        cn = self.counters
        if not cn.frozen or self.relearn_after_s is None or cn.frozen_at_s is None:
            return
        if cn.frozen_reason in ("plant_change", "learner_error"):
            return  # the agent restarts it when the new vehicle is identified; an error stays
        if cn.relearns >= self.max_relearns or not hasattr(self.learner, "reset"):
            return
        if now_s - cn.frozen_at_s < self.relearn_after_s:
            return
        self._decisions.put((None, False, None))
        cn.relearns += 1
        cn.relearns_total += 1
        cn.frozen, cn.frozen_reason, cn.frozen_at_s = False, "", None
        cn.consecutive_rejections = 0
        cn.critic_rejections = 0
        cn.p_diverged_in_row = 0

    def _freeze(self, why: str, now_s: float) -> None:
        cn = self.counters
        if not cn.frozen:
            cn.frozen, cn.frozen_reason, cn.frozen_at_s = True, why, now_s

    def freeze(self, why: str, now_s: float) -> None:
        """Stop learning now and fly the last accepted gain (a freeze for another reason
        is replaced: the caller knows better why the data are no good; a learner error
        stays the reason)."""
        cn = self.counters
        if cn.error:
            why = "learner_error"
        cn.frozen, cn.frozen_reason, cn.frozen_at_s = True, why, now_s

    def relearn(self, centre: Array | None = None) -> None:
        """Unfreeze with a fresh critic around the gain in use, its cost centred on
        ``centre`` (``[ξ; u]`` at the operating point) when given.  Counts as a restart
        only for a freeze the worker decided itself.  Nothing restarts a learner that
        failed (``error``): its thread has ended."""
        cn = self.counters
        if cn.error:
            return
        self._decisions.put((None, False, None if centre is None else np.array(centre)))
        cn.frozen, cn.frozen_reason, cn.frozen_at_s = False, "", None
        cn.consecutive_rejections = 0
        cn.critic_rejections = 0
        cn.p_diverged_in_row = 0
        cn.relearns = 0

    def rebase(self, Ad: Array, Bd: Array, limits: GuardLimits,
               reference_P: Array | None) -> None:
        """Judge candidates against another model from now on (an identified vehicle)."""
        self._guard = (np.array(Ad), np.array(Bd), limits)
        self.reference_P = None if reference_P is None else np.array(reference_P)

    def apply(self, cmd: LearnerCommand) -> None:
        """Perform one of the tick's commands."""
        if isinstance(cmd, Freeze):
            self.freeze(cmd.why, cmd.t_s)
        elif isinstance(cmd, Relearn):
            self.relearn(cmd.centre)
        else:
            self.rebase(cmd.Ad, cmd.Bd, cmd.limits, cmd.reference_P)

    def results(self, now_s: float) -> LearnerResults:
        """:meth:`poll` and everything the tick reads of the worker, as one value."""
        events = self.poll(now_s)
        notices = self.take_notices()
        cn = self.counters
        return LearnerResults(tuple(events), tuple(notices),
                              replace(cn, rejected=dict(cn.rejected)), self.snapshot())

    def snapshot(self) -> dict[str, Any]:
        cn = self.counters
        return {"steps": cn.steps, "deadline_misses": cn.deadline_misses,
                "accepted": cn.accepted, "rejected": dict(cn.rejected),
                "dropped_samples": cn.dropped_samples, "frozen": cn.frozen,
                "critic_restarts": cn.critic_restarts,
                "frozen_reason": cn.frozen_reason, "relearns": cn.relearns_total,
                "saves": cn.saves, "save_errors": cn.save_errors, "error": cn.error}


def learner_counters(snapshot: dict[str, Any]) -> dict[str, Any]:
    """The learner's counters in a run-log ``telemetry`` record, from
    :meth:`LearnerWorker.snapshot` (``{}``: no learner)."""
    return {"deadline_misses": int(snapshot.get("deadline_misses", 0)),
            "gain_updates_accepted": int(snapshot.get("accepted", 0)),
            "rejected_by_reason": dict(snapshot.get("rejected", {})),
            "learner_frozen": bool(snapshot.get("frozen", False)),
            "learner_error": str(snapshot.get("error", "")),
            "gain_save_errors": int(snapshot.get("save_errors", 0))}


class InlineLearnerWorker(LearnerWorker):
    """The same worker with its steps run in line by :meth:`submit` (no thread), for a
    simulation on its own clock: a result is polled by the tick after the one that submitted
    it, as with the thread, and a step's compute time is modelled, not measured:
    :data:`STEP_S`, or :data:`CANDIDATE_STEP_S` for a step that proposes a candidate (the
    critic solve and the guard), plus the injected delay (``learner.inject_delay_ms``), which
    is added to the clock instead of slept.  Same samples, same deadline misses."""

    STEP_S = 0.35e-3
    CANDIDATE_STEP_S = 1.7e-3
    """Median cost of an LSTD-Q step without / with a candidate (36 features), measured on
    this project's 2-core machine (Python 3.11, numpy, idle): 0.34 ms and 1.72 ms."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._sleep = lambda s: None  # the injected delay is modelled in _finished_s

    def _finished_s(self, submitted_s: float, c: Candidate | None) -> float:
        return submitted_s + self.inject_delay_s + (
            self.CANDIDATE_STEP_S if c is not None else self.STEP_S)

    def __enter__(self) -> LearnerWorker:
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        if self.counters.save_pending:
            self._save()

    def submit(self, xi: Array, u: Array, xi_next: Array) -> None:
        if self.counters.frozen:
            return
        try:
            self._apply_decisions()
            self._retry_save()
            self._out.put(self.step((xi, u, xi_next, self.clock())))
        except Exception as e:  # as in the thread: the tick freezes learning on it
            self.error = e
