"""How long a running job has left, from its own pace.

The stage weights (`worker.pipeline`) say roughly what share of a job each stage takes,
but a job's stages rarely keep to them: the body fit of a long clip on a busy machine
may take 5x its share. So the estimate measures, as the job runs:

- the running stage's own rate: the share of it done per second (its progress comes
  from frames done or solver iterations), which gives its own time left;
- the job's pace: seconds per unit of stage weight over what has run so far (finished
  stages plus the running one's done share), which prices the stages still to come.

Early in a stage its own rate is noisy, so its time left is blended from the weight-based
guess (pace x weight left) towards its own rate as its progress grows, fully its own
once `TRUST_AT` of it is done.
"""

from __future__ import annotations

from collections.abc import Sequence

# The running stage's own rate is fully trusted once this share of it is done.
TRUST_AT = 0.2
# The recent rate is over this share of the running stage's time so far, and at least
# this many seconds.
RECENT = 0.5
RECENT_MIN_S = 5.0
# No estimate before the job has run this long (seconds) or this share of its weight.
MIN_ELAPSED_S = 1.0
MIN_DONE = 0.01


class EtaEstimator:
    """Seconds left of a job whose stages have the weights `weights` (any positive
    scale), fed with monotonic times in seconds by the caller (so a test can drive it
    with its own clock)."""

    def __init__(self, weights: Sequence[float], now: float) -> None:
        self.weights = [max(0.0, float(w)) for w in weights]
        self.t0 = now
        self.durations: dict[int, float] = {}  # finished stage index -> seconds
        self.index: int | None = None
        self.stage_t0 = now
        self.samples: list[tuple[float, float]] = []  # the running stage's (time, progress)

    def begin(self, index: int, now: float) -> None:
        """Stage `index` starts at `now`; the stage running before it (if any) ended."""
        if self.index is not None and self.index != index:
            self.durations[self.index] = now - self.stage_t0
        if self.index != index:
            self.index, self.stage_t0 = index, now
            self.samples = [(now, 0.0)]

    def eta(self, stage_progress: float, now: float) -> float | None:
        """Seconds left for the whole job when the running stage is `stage_progress`
        (0..1) done at `now`; None while too little has run to tell."""
        if self.index is None:
            return None
        i, sp = self.index, max(0.0, min(1.0, stage_progress))
        w_cur = self.weights[i] if i < len(self.weights) else 0.0
        t_cur = max(0.0, now - self.stage_t0)
        t_done = sum(self.durations.values())
        w_done = sum(self.weights[k] for k in self.durations if k < len(self.weights))
        units = w_done + w_cur * sp
        total = sum(self.weights) or 1.0
        if now - self.t0 < MIN_ELAPSED_S or units / total < MIN_DONE:
            return None
        pace = (t_done + t_cur) / units  # seconds per unit of weight, this job so far
        guess = pace * w_cur * (1.0 - sp)
        if not self.samples or sp >= self.samples[-1][1]:
            self.samples.append((now, sp))
        if sp > 0 and t_cur > 0:
            own = max(t_cur * (1.0 - sp) / sp, self._recent_left(sp, now, t_cur))
            a = min(1.0, sp / TRUST_AT)
            cur_left = a * own + (1.0 - a) * guess
        else:
            cur_left = guess
        later = pace * sum(self.weights[i + 1:])
        return max(0.0, cur_left + later)

    def _recent_left(self, sp: float, now: float, t_cur: float) -> float:
        """The running stage's time left at its recent rate: over the last `RECENT` share
        of its time so far (at least `RECENT_MIN_S` seconds). A stage whose progress slows
        (an optimiser's later rounds) is judged by how it goes now."""
        since = now - max(RECENT_MIN_S, RECENT * t_cur)
        t_then, sp_then = next(((t, p) for t, p in self.samples if t >= since),
                               self.samples[0])
        if now - t_then <= 0 or sp <= sp_then:
            return 0.0
        return (1.0 - sp) * (now - t_then) / (sp - sp_then)
