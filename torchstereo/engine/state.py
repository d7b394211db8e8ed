"""The state of a streaming pass: what a checkpoint holds and a resume restores."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchstereo.stats import CovarianceAccumulator

TIMERS = ("generate_s", "render_s", "display_s", "accumulate_s", "total_s")


@dataclass
class StreamState:
    """Everything a rank accumulates, all on one device.

    ``accumulators``: the float64 moments of each class stream (``absent/beta=…``,
    ``present/<point>``). ``blocks``: with paired blocks, the moments of the block in progress
    (merged into ``accumulators`` when it ends) and ``block_record``, the estimate of every
    finished block per grid point. ``history``: running estimates kept for ``/convergence``.
    ``samples``: a few displayed images of each stream. ``readout_sample``: the readout
    vectors of the first ``sample_rows`` images of each stream, float64 (in this rank's rows;
    zeros in the others', so that a sum over ranks merges them), whose decision variables give the
    non-Gaussian interval (torchstereo.stats.influence). ``next_step``: where a resume starts.
    """

    accumulators: dict[str, CovarianceAccumulator]
    blocks: dict[str, CovarianceAccumulator] | None = None
    block_record: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    history: dict[str, list[float]] = field(
        default_factory=lambda: {"n_images": [], "snr": [], "ci_low": [], "ci_high": []}
    )
    samples: dict[str, Tensor] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMERS, 0.0))
    next_step: int = 0
    readout_sample: dict[str, Tensor] = field(default_factory=dict)
    sample_rows: int = 0
    _sample_sizes: dict[str, int] = field(default_factory=dict, repr=False)

    @classmethod
    def create(
        cls,
        sizes: dict[str, int],
        *,
        device: torch.device,
        max_bytes: int,
        paired_blocks: bool = False,
        points: tuple[str, ...] = (),
        totals: bool = True,
        sample_rows: int = 0,
    ) -> StreamState:
        """Empty moments of length ``sizes[name]`` for each stream, on ``device``; without
        ``totals`` (a jackknife pass, whose totals are known) only the blocks' moments; the
        readout vectors of images ``0 … sample_rows − 1`` of each stream are kept."""

        def fresh() -> dict[str, CovarianceAccumulator]:
            return {
                name: CovarianceAccumulator(p, max_bytes=max_bytes, device=device)
                for name, p in sizes.items()
            }

        record = {name: {"n_images": [], "snr": [], "snr2_unbiased": []} for name in points}
        state = cls(fresh() if totals else {}, fresh() if paired_blocks else None, record)
        state.sample_rows = int(sample_rows)
        state._sample_sizes = dict(sizes)
        return state

    def keep_readout(self, name: str, indices: Tensor, vectors: Tensor) -> None:
        """Copy the rows of the batch ``vectors`` whose image ``indices`` (a contiguous CPU
        range) fall below ``sample_rows`` into the stream's readout sample."""
        if not self.sample_rows:
            return
        if not self.readout_sample:  # in the readout's dtype, for every stream at once
            self.readout_sample = {
                stream: vectors.new_zeros((self.sample_rows, p))
                for stream, p in self._sample_sizes.items()
            }
        start = int(indices[0])
        stop = min(int(indices[-1]) + 1, self.sample_rows)
        if start < stop:
            self.readout_sample[name][start:stop].copy_(vectors[: stop - start])

    @property
    def current(self) -> dict[str, CovarianceAccumulator]:
        """The accumulators that a batch updates: the open block's, or the totals."""
        return self.blocks if self.blocks is not None else self.accumulators

    def close_block(self) -> None:
        """Merge the open block into the totals (where kept) and open an empty one."""
        for name, acc in self.blocks.items():
            if name in self.accumulators:
                self.accumulators[name].merge(acc)
        self.blocks = {
            name: CovarianceAccumulator(acc.p, max_bytes=acc.max_bytes, device=acc.device)
            for name, acc in self.blocks.items()
        }

    def tensors(self) -> Iterator[Tensor]:
        """Every tensor the state holds (to check where they live)."""
        for group in (self.accumulators, self.blocks or {}):
            for acc in group.values():
                yield from (acc._mean, acc._m)
        yield from self.samples.values()
        yield from self.readout_sample.values()

    def state_dict(self) -> dict:
        return {
            "next_step": self.next_step,
            "accumulators": {name: acc.state_dict() for name, acc in self.accumulators.items()},
            "block_accumulators": None
            if self.blocks is None
            else {name: acc.state_dict() for name, acc in self.blocks.items()},
            "block_record": self.block_record,
            "history": self.history,
            "samples": dict(self.samples),
            "readout_sample": dict(self.readout_sample),
            "timing": dict(self.timing),
        }

    def load_state_dict(self, state: dict) -> StreamState:
        for name, acc in self.accumulators.items():
            acc.load_state_dict(state["accumulators"][name])
        if self.blocks is not None:
            for name, acc in self.blocks.items():
                acc.load_state_dict(state["block_accumulators"][name])
            self.block_record = state["block_record"]
        device = next(iter({**self.accumulators, **(self.blocks or {})}.values())).device
        self.samples = {name: views.to(device) for name, views in state["samples"].items()}
        if self.sample_rows:
            self.readout_sample = {
                name: rows.to(device) for name, rows in state["readout_sample"].items()
            }
        self.history = state["history"]
        self.timing.update(state["timing"])
        self.next_step = int(state["next_step"])
        return self
