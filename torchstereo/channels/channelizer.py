"""Channelizer: images ``Tensor[B, views, H, W]`` → channel outputs ``Tensor[B, n_outputs]``.

A channelized Hotelling observer (CHO) sees ``v = Uᵀ L`` instead of the data vector L
(Eq. 21: ``L = Lˡ ⊕ Lʳ``, the views one after the other, each row by row). With the channel
matrix ``U`` (pixels × channels) the channelized moments are ``Δ_v = UᵀΔ`` and
``K_v = UᵀKU``, and the channelized Hotelling SNR² is ``ΔᵀU(UᵀKU)⁺UᵀΔ`` (Eq. 4 on ``v``,
``torchstereo.stats.hotelling_form``); the estimators of ``torchstereo.stats`` apply to ``v``
with p = number of channel outputs.

Two layouts:

- per-view channels ``Tensor[n, H, W]``: the same 2D channels applied to every view, outputs
  concatenated view by view (``[v⁰₀ … v⁰ₙ₋₁, v¹₀ …]``): the stereo CHO, and the first stage
  of the multi-slice CHOs when the views are slices; ``n_outputs = views · n``;
- whole-stack channels ``Tensor[n, views, H, W]``: each channel spans all views (3D channels
  of the vCHO, or a channel restricted to one slice for the ssCHO); ``n_outputs = n``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from torchstereo._validate import check_images
from torchstereo.stats.threads import one_thread
from torchstereo.volumes._parallel import parallel_chunks, volume_threads


class Channelizer(nn.Module):
    """Apply a fixed channel set to rendered images.

    Args:
        channels: ``Tensor[n, H, W]`` (per-view) or ``Tensor[n, views, H, W]`` (whole-stack).
            Stored as float64; outputs are float64.

    Example:
        >>> import torch
        >>> from torchstereo.channels import Channelizer, laguerre_gauss_2d
        >>> cho = Channelizer(channels=laguerre_gauss_2d(4, 10.0, 32))
        >>> cho(torch.randn(8, 2, 32, 32)).shape  # stereo CHO: 4 channels per view
        torch.Size([8, 8])
    """

    def __init__(self, *, channels: Tensor) -> None:
        super().__init__()
        if not isinstance(channels, Tensor) or channels.ndim not in (3, 4):
            shape = tuple(channels.shape) if isinstance(channels, Tensor) else type(channels)
            raise ValueError(
                "channels must be a Tensor[n, H, W] (per view) or Tensor[n, views, H, W]; "
                f"got {shape}"
            )
        if channels.shape[0] < 1 or not bool(torch.isfinite(channels).all()):
            raise ValueError("channels must hold at least one channel and only finite values")
        self.register_buffer("channels", channels.detach().to(torch.float64).contiguous())

    @property
    def per_view(self) -> bool:
        """True for per-view 2D channels ``[n, H, W]``."""
        return self.channels.ndim == 3

    @property
    def n_channels(self) -> int:
        """Number of channels ``n`` (per view for per-view channels)."""
        return int(self.channels.shape[0])

    def n_outputs(self, views: int) -> int:
        """Length of the channel-output vector for images with ``views`` views."""
        return self.n_channels * views if self.per_view else self.n_channels

    def _check_shape(self, v: int, h: int, w: int) -> None:
        want = tuple(self.channels.shape[1:])
        got = (h, w) if self.per_view else (v, h, w)
        if got != want:
            layout = "(H, W)" if self.per_view else "(views, H, W)"
            raise ValueError(f"images have {layout} = {got} but the channels expect {want}")

    def forward(self, images: Tensor) -> Tensor:
        """Channel outputs ``Tensor[B, n_outputs]`` (float64) of ``images[B, views, H, W]`` (a
        tensor or a NumPy array)."""
        if isinstance(images, np.ndarray):
            images = torch.from_numpy(images)
        b, v, h, w = check_images(images)
        self._check_shape(v, h, w)
        u = self.channels.to(images.device).reshape(self.n_channels, -1)
        if self.per_view:  # (B·views, H·W) @ (H·W, n)
            return _project(images.reshape(b * v, h * w), u).reshape(b, v * self.n_channels)
        return _project(images.reshape(b, v * h * w), u)

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        """Dense float64 channel matrix ``U [views·H·W, n_outputs]`` with ``v = Uᵀ vec(L)``."""
        v, h, w = (int(s) for s in image_shape)
        self._check_shape(v, h, w)
        if not self.per_view:
            return self.channels.reshape(self.n_channels, -1).T.contiguous()
        p = h * w
        flat = self.channels.reshape(self.n_channels, p).T
        out = torch.zeros(v * p, v * self.n_channels, dtype=torch.float64)
        for k in range(v):
            out[k * p : (k + 1) * p, k * self.n_channels : (k + 1) * self.n_channels] = flat
        return out

    def moments(
        self, delta: Tensor, covariance: Tensor, image_shape: Sequence[int] | None = None
    ) -> tuple[Tensor, Tensor]:
        """Channelized moments ``(UᵀΔ [n_out], UᵀKU [n_out, n_out])``, float64.

        Args:
            delta: mean difference, ``Tensor[views, H, W]`` or flat ``Tensor[p]``.
            covariance: ``Tensor[p, p]``, dense or sparse COO (e.g. a renderer's ``A K Aᵀ``).
            image_shape: ``(views, H, W)``; required when ``delta`` is flat.
        """
        if image_shape is None:
            if delta.ndim != 3:
                raise ValueError("image_shape (views, H, W) is required when delta is flat")
            image_shape = tuple(delta.shape)
        u = self.matrix(image_shape)
        p = u.shape[0]
        d = delta.reshape(-1).to(torch.float64)
        if d.numel() != p:
            raise ValueError(f"delta has {d.numel()} entries but image_shape gives p = {p}")
        if tuple(covariance.shape) != (p, p):
            raise ValueError(f"covariance must be [{p}, {p}]; got {tuple(covariance.shape)}")
        cov = covariance.to(torch.float64)
        ku = torch.sparse.mm(cov, u) if cov.is_sparse else cov @ u
        kv = u.T @ ku
        return u.T @ d, 0.5 * (kv + kv.T)

    def extra_repr(self) -> str:
        layout = "per_view" if self.per_view else "whole_stack"
        return f"channels={tuple(self.channels.shape)}, layout={layout}"


#: Elements of the float64 block that :func:`_project` converts at a time (4 MiB): large
#: enough that each matrix product amortises its call, small enough to stay in the L3 cache.
PROJECT_BLOCK = 1 << 19

#: Projections onto at most this many channels run on one CPU thread (:func:`_project`).
THIN_CHANNELS = 32


def _project(rows: Tensor, channels: Tensor) -> Tensor:
    """``rows @ channelsᵀ`` in float64, ``(R, n)``.

    The rows are converted to float64 a block of :data:`PROJECT_BLOCK` elements at a time into
    a reused buffer, so that the float64 copy stays small instead of doubling the batch in
    memory, and each block is projected as ``channels @ blockᵀ`` (the layout in which a matrix
    product with few channels runs fastest). A projection onto few channels
    (:data:`THIN_CHANNELS`) reads memory more than it computes: on the CPU each block runs on
    one intra-op thread (:func:`torchstereo.stats.threads.one_thread`), since two threads gain
    little on one block and, on a machine where another process holds a core, wait on each
    other at every call. From :data:`PARALLEL_BLOCKS` blocks on, the blocks are shared between
    the CPU threads instead, each thread projecting whole blocks of its own contiguous range
    with one intra-op thread (:func:`torchstereo.volumes._parallel.parallel_chunks`): every
    block is the same block as on one thread, so the values are the same bit for bit.
    """
    n_rows, cols = rows.shape
    out = torch.empty((n_rows, channels.shape[0]), dtype=torch.float64, device=rows.device)
    if n_rows == 0:
        return out
    step = max(1, min(n_rows, PROJECT_BLOCK // max(1, cols)))
    n_blocks = -(-n_rows // step)
    convert = rows.dtype != torch.float64

    def project_blocks(first: int, stop: int) -> None:
        buffer = None
        if convert:
            buffer = torch.empty((step, cols), dtype=torch.float64, device=rows.device)
        for start in range(first * step, min(stop * step, n_rows), step):
            block = rows[start : start + step]
            if convert:
                block = buffer[: len(block)].copy_(block)
            out[start : start + step] = torch.mm(channels, block.T).T

    thin = rows.device.type == "cpu" and channels.shape[0] <= THIN_CHANNELS
    if thin and n_blocks >= PARALLEL_BLOCKS:
        with volume_threads():
            parallel_chunks(project_blocks, n_blocks, min_per_worker=PARALLEL_BLOCKS // 2)
        return out
    with one_thread(thin):
        project_blocks(0, n_blocks)
    return out


#: Blocks of :func:`_project` from which the CPU threads share them (two blocks per thread at
#: least, so that each thread's call amortises its start).
PARALLEL_BLOCKS = 4
