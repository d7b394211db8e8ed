"""One process on one device: the part of Lightning Fabric's interface a run uses, without
importing Lightning.

With one rank every collective of the engine is the identity (the moments' merge, the stop and
resume agreements short-circuit on ``world_size == 1``), so a single-process run needs Fabric
only for its device choice and ``launch``. Importing ``lightning_fabric`` pulls in
``torch._dynamo``, a large part of a short run's start (docs/RESULTS.md, "Measurements behind
the code's choices"). :func:`make_fabric`
(the ``fabric=default`` config) therefore returns a :class:`SingleProcess` for one device and
one node, and a ``lightning_fabric.Fabric`` for anything else (several processes or GPUs,
several nodes, a strategy or precision named explicitly).
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["SingleProcess", "make_fabric"]

#: Fabric's accelerator names for one device, and what "auto" picks first.
_ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")


def _device(accelerator: str) -> torch.device:
    """Fabric's choice for one device: CUDA, then MPS, for ``auto``; the named kind otherwise."""
    cuda = torch.cuda.is_available()
    mps = bool(getattr(torch.backends, "mps", None) and torch.backends.mps.is_available())
    if accelerator == "auto":
        return (
            torch.device("cuda", 0) if cuda else torch.device("mps") if mps else torch.device("cpu")
        )
    if accelerator in ("gpu", "cuda"):
        if not cuda:
            raise ValueError(f"fabric.accelerator={accelerator} but no CUDA device is available")
        return torch.device("cuda", 0)
    if accelerator == "mps":
        if not mps:
            raise ValueError("fabric.accelerator=mps but MPS is not available")
        return torch.device("mps")
    return torch.device("cpu")


class SingleProcess:
    """Rank 0 of a world of one on one device, with Fabric's names (``device``, ``global_rank``,
    ``world_size``, ``launch``, ``barrier``, ``all_gather``, ``all_reduce``, ``broadcast``)."""

    global_rank = 0
    local_rank = 0
    node_rank = 0
    world_size = 1

    def __init__(self, accelerator: str = "auto") -> None:
        if accelerator not in _ACCELERATORS:
            raise ValueError(
                f"fabric.accelerator must be one of {_ACCELERATORS}, got {accelerator!r}"
            )
        self.device = _device(accelerator)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)

    @classmethod
    def on(cls, device: torch.device | str) -> SingleProcess:
        """The world of one on ``device`` as it is (a pass in memory on an observer's
        device)."""
        world = cls("cpu")
        world.device = torch.device(device)
        return world

    def launch(self, function, *args: Any, **kwargs: Any) -> Any:
        return function(self, *args, **kwargs)

    def barrier(self, name: str | None = None) -> None:
        return None

    def all_gather(self, data: Any, group: Any = None, sync_grads: bool = False) -> Any:
        return data

    def all_reduce(self, data: Any, group: Any = None, reduce_op: str = "mean") -> Any:
        return data

    def __repr__(self) -> str:
        return f"SingleProcess(device={self.device})"


def make_fabric(
    *,
    accelerator: str = "auto",
    devices: int | str = 1,
    strategy: str = "auto",
    num_nodes: int = 1,
    precision: str = "32-true",
):
    """:class:`SingleProcess` for one device on one node (strategy ``auto``, precision
    ``32-true``), else ``lightning_fabric.Fabric`` with the same arguments."""
    single = (
        str(devices) == "1"
        and int(num_nodes) == 1
        and strategy in ("auto", "single_device")
        and str(precision) in ("32-true", "32")
        and accelerator in _ACCELERATORS
    )
    if single:
        return SingleProcess(accelerator)
    from lightning_fabric import Fabric

    return Fabric(
        accelerator=accelerator,
        devices=devices,
        strategy=strategy,
        num_nodes=num_nodes,
        precision=precision,
    )
