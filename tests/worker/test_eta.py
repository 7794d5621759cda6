"""The ETA from the job's own pace, driven by a controlled clock."""

from __future__ import annotations

import numpy as np
import pytest

from worker.eta import EtaEstimator


def run(est: EtaEstimator, index: int, seconds: float, t: float, steps: int = 50,
        ) -> list[tuple[float, float | None, float]]:
    """Stage `index` running `seconds` at a steady rate from time `t`: (stage progress,
    eta, time) at each step."""
    est.begin(index, t)
    out = []
    for k in range(1, steps + 1):
        now = t + seconds * k / steps
        out.append((k / steps, est.eta(k / steps, now), now))
    return out


def test_the_eta_converges_on_a_slow_stage():
    # the weights say three equal thirds; the last stage is 10x slower than that, and its
    # steps (frames or solver iterations) take uneven times
    rng = np.random.default_rng(0)
    est = EtaEstimator([1, 1, 1], now=0.0)
    run(est, 0, 10.0, 0.0)
    run(est, 1, 10.0, 10.0)
    steps = rng.uniform(0.5, 1.5, 100)
    steps *= 100.0 / steps.sum()
    est.begin(2, 20.0)
    done = 20.0
    end = 20.0 + 100.0
    for k, dt in enumerate(steps, 1):
        done += dt
        eta = est.eta(k / 100, done)
        if 0.3 <= k / 100 <= 0.8:
            assert eta == pytest.approx(end - done, rel=0.2), (k, eta, end - done)
    # at the slow stage's start the weights guessed 10 s; at its middle its own rate rules
    est2 = EtaEstimator([1, 1, 1], now=0.0)
    run(est2, 0, 10.0, 0.0)
    run(est2, 1, 10.0, 10.0)
    est2.begin(2, 20.0)
    assert est2.eta(0.0, 20.0) == pytest.approx(10.0)
    assert est2.eta(0.5, 70.0) == pytest.approx(50.0)


def test_a_machine_slower_than_the_weights_everywhere():
    weights = [0.02, 0.08, 0.35, 0.2, 0.25, 0.06, 0.04]
    secs = [w * 1000 for w in weights]  # 1000 s for the job; weights sum to 1
    est = EtaEstimator(weights, now=0.0)
    t = 0.0
    for i, s in enumerate(secs):
        for _sp, eta, now in run(est, i, s, t, steps=10):
            if i >= 1:
                assert eta == pytest.approx(1000.0 - now, rel=0.2, abs=1.0)
        t += s


def test_a_stage_that_slows_down_is_judged_by_its_recent_rate():
    # an optimiser's first half of its steps in 10 s, the second half 5x slower (50 s)
    est = EtaEstimator([1.0], now=0.0)
    est.begin(0, 0.0)
    for k in range(1, 101):
        sp = k / 100
        now = 20.0 * sp if sp <= 0.5 else 10.0 + 100.0 * (sp - 0.5)
        eta = est.eta(sp, now)
        if 0.7 <= sp <= 0.95:
            assert eta == pytest.approx(60.0 - now, rel=0.2), (sp, eta, 60.0 - now)


def test_no_estimate_before_anything_ran():
    est = EtaEstimator([1, 1], now=0.0)
    assert est.eta(0.0, 0.0) is None
    est.begin(0, 0.0)
    assert est.eta(0.0, 0.5) is None
    assert est.eta(0.5, 10.0) == pytest.approx(10.0 + 20.0)  # 10 s left of it, 20 s after
