"""Copies from the host to the device that do not make the host wait for the device.

What a batch needs from the host (the lumps and blobs drawn on the CPU, display and internal
noise, Philox keys) is small, but a copy from pageable host memory to a CUDA device
synchronises the stream: the host then waits for every kernel queued before it, and cannot
draw batch k + 1 while the device renders and accumulates batch k. :func:`to_device` copies
through page-locked memory without blocking instead; PyTorch's caching host allocator keeps
the page-locked block until the copy has run, so the source may be dropped at once.
"""

from __future__ import annotations

import torch

__all__ = ["to_device"]


def to_device(
    tensor: torch.Tensor, device: torch.device | str, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """``tensor`` as ``dtype`` on ``device``, without waiting for the device.

    The dtype is converted where the tensor is (on the host, before the copy). A CPU tensor
    goes to CUDA through page-locked memory, to any other device with ``non_blocking=True``,
    and stays itself on the CPU.
    """
    device = torch.device(device)
    if dtype is not None and tensor.dtype != dtype:
        tensor = tensor.to(dtype)
    if tensor.device == device or (device.type == tensor.device.type and device.index is None):
        return tensor
    if device.type == "cuda" and tensor.device.type == "cpu":
        tensor = tensor.pin_memory()
    return tensor.to(device, non_blocking=True)
