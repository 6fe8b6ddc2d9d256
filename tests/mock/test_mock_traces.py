"""The mock's vertical response against real ArduCopter SITL (V4.7.0-dev) traces.

Every trace in ``tests/data/sitl-traces/`` is replayed into a mock ``Vehicle`` (pure
``Vehicle.step``, no sockets; noise and gusts off) by ``sitl_mock.fit``: the vehicle hovers at
the trace's altitude with its parameters, then gets the client's 50 Hz stream — the
acceleration targets at the trace's times, the velocity-zero brake or the silence where the
trace had them. See ``sitl_mock/fit.py`` for the replay and the measures.

Stated bounds, per trace:

* vertical speed: RMS of (mock − real) ≤ 15 % of the real vz RMS, both over the excitation +
  coast window;
* steps: the time to 63 % of the commanded acceleration and the peak acceleration each within
  20 % of the real one.

A trace that cannot be matched keeps the bound and is marked xfail(strict=True) with the
reason; ``python -m sitl_mock.fit`` prints the whole table (also in sitl_mock/README.md).
"""

from __future__ import annotations

import pytest

from sitl_mock import fit

TRACES = {t.name: t for t in fit.load_traces()}

CANNOT_MATCH = {
    "noise_floor": (
        "no excitation: the real vz (RMS 3 mm/s) is the EKF's slow drift (vz 5 → 3 mm/s, "
        "6 cm in 20 s, as GPS/baro fusion moves the position estimate the controller holds); "
        "the noise-free mock flies the 4.5 mm/s it started with, an error of 1.2 mm/s = 40 % "
        "of that RMS, and the bound (0.45 mm/s) is below anything a mock without an EKF shows"
    ),
}


def test_every_recorded_trace_is_replayed() -> None:
    files = {p.stem for p in fit.TRACE_DIR.glob("*.csv")}
    assert files == set(TRACES)
    assert set(CANNOT_MATCH) <= files


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=CANNOT_MATCH[n]))
        if n in CANNOT_MATCH
        else n
        for n in sorted(TRACES)
    ],
)
def test_the_mock_flies_the_sitl_trace_within_the_stated_bounds(name: str) -> None:
    f = fit.fit(TRACES[name])
    assert f.ratio <= fit.RMS_RATIO_MAX, (
        f"{name}: vz RMS error {f.rms_error:.4f} m/s is {f.ratio:.1%} of the trace's "
        f"{f.rms_real:.4f} m/s"
    )
    if f.is_step:
        assert abs(f.d63_mock / f.d63_real - 1.0) <= fit.STEP_REL_TOL, (
            f"{name}: 63 % after {f.d63_mock:.3f} s, real {f.d63_real:.3f} s"
        )
        assert abs(f.peak_mock / f.peak_real - 1.0) <= fit.STEP_REL_TOL, (
            f"{name}: peak {f.peak_mock:.2f} m/s², real {f.peak_real:.2f} m/s²"
        )
