"""The learner registry: one row per ``learner.kind``.

Adding a learner is one module (its math under ``swarm_service/control/``, satisfying
:class:`~swarm_service.agent.learning.Learner`) plus one row in :data:`LEARNERS`.  Everything
that names a learner kind reads this table: the config's allowed ``learner.kind`` values, the
``--learner`` choices of ``swarm agent`` and ``swarm demo``, and the agent's
:func:`make_learner`.

Importing this module imports no learner: each row's ``build`` imports its module when called
(``swarm agent`` with ``fixed`` never loads scipy).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarm_service.agent.learning import Learner
    from swarm_service.config import LearnerConfig
    from swarm_service.control.linalg import Array
    from swarm_service.control.models import Problem

Build = Callable[["LearnerConfig", "Problem", "Array"], "Learner | None"]


@dataclass(frozen=True)
class LearnerSpec:
    """One registry row."""

    kind: str
    """The ``learner.kind`` value (and ``--learner`` choice)."""
    summary: str
    build: Build
    """``(learner config, the follower's problem, K_0) -> learner`` (None: fly K_0 only)."""
    watches_plant: bool = False
    """The agent watches for a plant change (a payload) and restarts this learner's critic on
    the re-identified vehicle."""


def _rls(lc: LearnerConfig, pr: Problem, K0: Array) -> Learner:
    from swarm_service.control.hdp import LstdQLearner, QPIConfig

    return LstdQLearner(pr.Qd, pr.Rd, K0, QPIConfig(
        mu=lc.mu, warmup=lc.warmup_samples, min_samples_per_policy=lc.min_samples_per_policy,
        linear_features=lc.linear_features, n_exo=1 if lc.exogenous else 0))


def _rls_paper(lc: LearnerConfig, pr: Problem, K0: Array) -> Learner:
    from swarm_service.control.hdp import HdpPaperLearner, lyapunov_value

    Ad, Bd = pr.discrete
    P0 = lyapunov_value(Ad, Bd, pr.Qd, pr.Rd, K0)
    return HdpPaperLearner(Ad, Bd, pr.Qd, pr.Rd, K0, P0, mu=lc.mu)


def _qr_solver(lc: LearnerConfig, pr: Problem, K0: Array) -> Learner:
    from swarm_service.control.qr_solver import QRBatchLearner

    return QRBatchLearner(pr.Qd, pr.Rd, K0, max(32, round(lc.qr_batch_s / pr.Ts)))


def _fixed(lc: LearnerConfig, pr: Problem, K0: Array) -> None:
    return None


LEARNERS: Mapping[str, LearnerSpec] = MappingProxyType({s.kind: s for s in (
    LearnerSpec("rls", "LSTD-Q critic by QR-RLS with forgetting (the default)", _rls,
                watches_plant=True),
    LearnerSpec("rls-paper", "Algorithm 2 (RLSmu-QR-HDP-DLQR) as printed", _rls_paper),
    LearnerSpec("qr-solver", "Algorithm 1: one batch QR-solver update after qr_batch_s",
                _qr_solver),
    LearnerSpec("fixed", "no learning: fly K_0", _fixed),
)})
"""Every learner kind, the default (``rls``) first."""

KINDS: tuple[str, ...] = tuple(LEARNERS)


def make_learner(lc: LearnerConfig, pr: Problem, K0: Array) -> Learner | None:
    """The learner of kind ``lc.kind`` (the config has checked it is a registered kind)."""
    return LEARNERS[lc.kind].build(lc, pr, K0)
