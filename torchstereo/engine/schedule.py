"""Which image indices each rank handles at each step, and when the loop stops to estimate."""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch


class Schedule:
    """Batch ``b`` holds indices ``[b·batch, (b + 1)·batch)`` of every class; at step ``s``
    rank ``r`` of ``R`` handles batch ``s·R + r``. All ranks take the same number of steps, so
    the collective merges at evaluation points line up.
    """

    def __init__(self, n_images: int, batch_size: int, world_size: int) -> None:
        self.n_images, self.batch_size, self.world_size = n_images, batch_size, world_size
        self.n_batches = math.ceil(n_images / batch_size)
        self.n_steps = math.ceil(self.n_batches / world_size)

    def indices(self, step: int, rank: int) -> torch.Tensor | None:
        batch = step * self.world_size + rank
        if batch >= self.n_batches:
            return None
        start = batch * self.batch_size
        return torch.arange(start, min(start + self.batch_size, self.n_images))

    def images_after(self, step: int) -> int:
        """Images per class accumulated over all ranks once ``step`` is done."""
        return min(self.n_images, (step + 1) * self.world_size * self.batch_size)

    def step_reaching(self, count: int) -> int:
        """The first step after which at least ``count`` images per class are accumulated
        (closed form: step ``s`` holds ``min(n, (s + 1)·R·b)`` images)."""
        if count > self.n_images:
            raise ValueError(f"count must be at most n_images={self.n_images}, got {count}")
        per_step = self.world_size * self.batch_size
        return min(max(math.ceil(count / per_step) - 1, 0), self.n_steps - 1)


def block_end_steps(schedule: Schedule, n_blocks: int) -> set[int]:
    """Steps after which each of ``n_blocks`` consecutive blocks of images ends."""
    return (
        {
            schedule.step_reaching(math.ceil(block * schedule.n_images / n_blocks))
            for block in range(1, n_blocks + 1)
        }
        if n_blocks
        else set()
    )


def evaluation_steps(
    schedule: Schedule, *, report_at: Iterable[int] = (), log_every: int | None = None
) -> dict[int, str]:
    """Steps after which the running estimate is computed: "log" (TensorBoard only) or
    "report" (also kept in ``/convergence``). The final estimate follows the last step."""
    steps: dict[int, str] = {}
    last = schedule.n_steps - 1
    for count in sorted(int(n) for n in report_at):
        step = schedule.step_reaching(count)
        if step < last:
            steps[step] = "report"
    if log_every:
        # one mark per step at most: the first multiple of log_every reached after each step
        # that a mark falls in, so the work follows the marks, never their product with steps
        every, per_step = int(log_every), schedule.world_size * schedule.batch_size
        count = every
        while count < schedule.n_images:
            step = schedule.step_reaching(count)
            if step >= last:
                break
            steps.setdefault(step, "log")
            count = max(count + every, ((step + 1) * per_step // every + 1) * every)
    return dict(sorted(steps.items()))
