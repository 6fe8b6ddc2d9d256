"""RC input: the throttle channel as a ground station overrides it (RC_CHANNELS_OVERRIDE).

The mock has no receiver, so the stick is low (1000 µs) unless overridden. As in ArduPilot
(RC_Channels::has_active_overrides, RC_OVERRIDE_TIME), an override holds until the ground
station releases it (0) or falls silent for RC_OVERRIDE_TIMEOUT_S; 65535 means "leave as is".
"""

from __future__ import annotations

RC_OVERRIDE_TIMEOUT_S = 3.0
RC_LOW_PWM = 1000


class RcThrottle:
    """Channel 3 [µs]: the overriding value and when it was last sent.

    Separate from the vehicle because an override has its own lifetime (set, release,
    timeout) that no flight rule touches; the modes only read :attr:`pwm`."""

    def __init__(self) -> None:
        self.pwm = RC_LOW_PWM
        self._override_s: float | None = None
        """When the override was last sent [s since boot]; None: not overridden."""

    def override(self, pwm: int, now_s: float) -> None:
        """RC_CHANNELS_OVERRIDE's chan3_raw: 0 releases, 800..2200 µs overrides, any other
        value (65535: no change) is ignored."""
        if pwm == 0:
            self._override_s = None
            self.pwm = RC_LOW_PWM
        elif 800 <= pwm <= 2200:
            self.pwm = pwm
            self._override_s = now_s

    def update(self, now_s: float) -> None:
        """Release an override not repeated for RC_OVERRIDE_TIMEOUT_S."""
        if self._override_s is not None and now_s - self._override_s > RC_OVERRIDE_TIMEOUT_S:
            self._override_s = None
            self.pwm = RC_LOW_PWM
