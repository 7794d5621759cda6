"""What the body fits share: the robust penalty and the staged Adam loop."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch


def gmof(r2: torch.Tensor, sigma: float) -> torch.Tensor:
    """Geman-McClure robust penalty of squared residuals."""
    s2 = sigma**2
    return s2 * r2 / (s2 + r2)


def run_adam(plan: Sequence[tuple[int, int, list[torch.Tensor] | list[dict], float]],
             energy: Callable[[int], tuple[torch.Tensor, dict[str, torch.Tensor]]],
             progress: Callable[[float], None] | None = None, total_steps: int | None = None,
             ) -> list[dict[str, float]]:
    """Minimise `energy(stage) -> (loss, terms)` with Adam, stage by stage.

    plan: (stage, steps, parameters or Adam parameter groups (dicts, a group's own "lr"
    overriding the stage's), learning rate) per stage, in order; progress(f) gets
    the share of `total_steps` done (default: the plan's steps). Returns each stage's last
    energy terms."""
    history = []
    done, n_total = 0, total_steps or sum(p[1] for p in plan)
    for stage, n, params, lr in plan:
        opt = torch.optim.Adam(params, lr=lr)
        for _ in range(n):
            opt.zero_grad()
            loss, terms = energy(stage)
            loss.backward()
            opt.step()
            done += 1
            if progress:
                progress(done / n_total)
        history.append({k: float(v.detach()) for k, v in terms.items()})
    return history
