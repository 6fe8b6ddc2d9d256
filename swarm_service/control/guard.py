"""Acceptance test for a learned gain candidate.

A candidate that is late, non-finite, not positive definite, destabilising for the nominal
model or outside the trust region is rejected; the caller keeps the previous gain.  The
reasons are the fixed vocabulary counted by the agent and shown by the monitor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm_service.control.linalg import Array, is_pd, spectral_radius

RejectReason = Literal["late", "non_finite", "not_pd", "destabilising", "trust_region"]
REJECT_REASONS: tuple[RejectReason, ...] = (
    "late", "non_finite", "not_pd", "destabilising", "trust_region",
)


@dataclass(frozen=True, eq=False)
class GuardLimits:
    """Named bounds of the candidate test."""

    max_spectral_radius: float = 0.999
    """Nominal closed loop ``Ā_d - B̄_d K`` must have all eigenvalues inside this radius."""
    trust_region: float = 25.0
    """Largest accepted relative gain change ``||K_new - K_old|| / ||K_old||`` in one update."""
    max_gain_norm: float = 1e4
    """Gains above this norm are treated as diverged."""
    reference_K: Array | None = None
    """Model-based reference gain (the Riccati gain of the nominal model), if any."""
    reference_radius: float = 0.5
    """Largest accepted relative distance ``||K_new - K_ref|| / ||K_ref||`` from the reference:
    the learner may adapt the gain to the real vehicle, but not wander off to a gain the
    nominal design would never fly (a biased critic under coloured disturbances does)."""


def check_candidate(
    K_new: Array,
    P_new: Array,
    K_old: Array,
    Ad: Array,
    Bd: Array,
    limits: GuardLimits,
) -> RejectReason | None:
    """Return why the candidate must be rejected, or ``None`` when it may be used."""
    if not (np.all(np.isfinite(K_new)) and np.all(np.isfinite(P_new))):
        return "non_finite"
    if float(np.linalg.norm(K_new)) > limits.max_gain_norm:
        return "non_finite"
    if not is_pd(P_new):
        return "not_pd"
    if spectral_radius(Ad - Bd @ K_new) >= limits.max_spectral_radius:
        return "destabilising"
    k_old = float(np.linalg.norm(K_old))
    if k_old > 0 and float(np.linalg.norm(K_new - K_old)) / k_old > limits.trust_region:
        return "trust_region"
    if limits.reference_K is not None:
        k_ref = float(np.linalg.norm(limits.reference_K))
        if float(np.linalg.norm(K_new - limits.reference_K)) > limits.reference_radius * k_ref:
            return "trust_region"
    return None
