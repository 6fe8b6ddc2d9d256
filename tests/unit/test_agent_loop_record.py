"""The loop's per-flight timing record carries enough to recount its own overruns and skips
(``bench/bench_swarm.py`` windows it by start time): a tick overran exactly when its lateness
plus execution exceeded one period."""

import numpy as np

from swarm_service.agent.loop import FixedRateLoop


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += max(0.0, s)


def test_timing_record_recounts_the_loops_overruns_and_skips():
    c = FakeClock()
    period = 0.01
    loop = FixedRateLoop(period, c, c.sleep)
    rng = np.random.default_rng(4)
    costs = rng.choice([0.001, 0.004, 0.012, 0.027], size=300, p=[0.8, 0.1, 0.07, 0.03])

    def tick(info):
        c.t += costs[info.index]

    loop.run(tick, max_ticks=300)
    rec = loop.stats.record()
    assert rec["ticks"] == 300 and len(rec["start_s"]) == 300
    assert np.all(np.diff(rec["start_s"]) > 0)
    over = skipped = 0
    for e, la in zip(rec["exec_s"], rec["lateness_s"], strict=True):
        excess = e + la - period
        if excess > 1e-9:
            over += 1
            skipped += int((excess + 1e-9) // period)
    assert over == rec["overruns"] == loop.stats.overruns > 0
    assert skipped == rec["skipped"] == loop.stats.skipped > 0
