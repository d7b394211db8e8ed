"""Fused kernels built by ``torch.compile`` (Inductor's C++ backend on the CPU), for measuring
them against the eager paths they would replace; the package itself never compiles.

- :func:`compiled_mip`: exact MIP with the gather and the maximum over each ray's taps fused, so
  that no ``(volumes, rays, taps, H′)`` sample tensor is materialised. Two formulations of the
  renderer's own per-volume taps (``mip_taps="voxels"``): ``direct`` reads every tap straight
  from the ``(D, H, W)`` volume and writes the image rows; ``table`` keeps the eager transpose
  into (z, x) rows of H′ values and fuses only the gather and the maximum.
- :func:`compiled_blob_sum`: the clustered-lumpy blob sum of
  :meth:`~torchstereo.volumes.ClusteredLumpy.evaluate` (every blob at every voxel) with the
  three table sums, the power of ``|d|²``, the square root and ``exp`` fused into one pass.

:func:`compile_problem` says in one line why ``torch.compile`` cannot build a kernel here (no
C++ compiler, for instance), so that a benchmark prints that instead of a rate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import torch
from torch import Tensor

from torchstereo.render import Renderer
from torchstereo.volumes import ClusteredLumpy
from torchstereo.volumes.clustered import _difference_tables

#: Formulations of the fused exact-MIP gather (:func:`compiled_mip`).
MIP_FORMULATIONS = ("direct", "table")


def compile_problem() -> str | None:
    """``None`` if ``torch.compile`` builds and runs a CPU kernel here; else why not, one line."""
    try:
        kernel = torch.compile(lambda a: (a * 2.0).sum(), dynamic=False)
        value = float(kernel(torch.ones(8)))
    except Exception as exc:  # any failure of the compiler stack means "not measured"
        return failure_line(exc)
    if value != 16.0:
        return f"a compiled test kernel returned {value}, not 16"
    return None


def failure_line(exc: BaseException) -> str:
    """An exception as one line: its type and the first line of its message."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else 'no message'}"


def first_call(fn: Callable, *args) -> tuple[float, str | None]:
    """Seconds of the first ``fn(*args)`` (compiling, or loading the kernel from torch's
    cache) and ``None``; or ``nan`` and the failure in one line."""
    start = time.perf_counter()
    try:
        fn(*args)
    except Exception as exc:  # a kernel that does not build is reported, not fatal
        return math.nan, failure_line(exc)
    return time.perf_counter() - start, None


def compiled_mip(renderer: Renderer, formulation: str) -> Callable[[Tensor], Tensor]:
    """Render ``(B, D, H, W)`` volumes as ``renderer`` does, by a fused compiled gather-max.

    ``renderer`` must be exact MIP with the per-volume table of voxels (``mip_taps="voxels"``,
    path ``rows_voxels``): its taps are the (z, x) voxel rows each ray crosses, padded with the
    ray's first tap, so a maximum over them is the exact traversal's (Eq. 14) pixel for pixel.
    Volumes go through in chunks of ``renderer``'s own size.
    """
    if formulation not in MIP_FORMULATIONS:
        raise ValueError(f"formulation must be one of {MIP_FORMULATIONS}; got {formulation!r}")
    if renderer.method != "mip" or renderer.path != "rows_voxels":
        raise ValueError(
            "renderer must be exact MIP with mip_taps='voxels' (path rows_voxels); "
            f"got method {renderer.method!r}, path {renderer.path!r}"
        )
    d, h, w = renderer.rig.volume_shape
    hp, wp = renderer.rig.image_shape
    if hp != h:
        raise ValueError(f"the fused kernels read whole image rows: H′ must equal H ({hp} ≠ {h})")
    table = renderer.table
    rows = table.index  # (rays, taps): rows k·W + i of the (z, x) table
    n_rays, taps = rows.shape
    views = n_rays // wp
    if formulation == "direct":
        offset = (rows // w) * (h * w) + rows % w  # voxel (k, 0, i)
        index = offset.view(views, 1, wp, taps) + (torch.arange(h) * w).view(1, h, 1, 1)

        def gather_max(flat: Tensor, index: Tensor) -> Tensor:
            return flat[:, index].amax(-1)  # (c, views, H′, W′)

        kernel = torch.compile(gather_max, dynamic=False)

        def chunk(xb: Tensor) -> Tensor:
            return kernel(xb.reshape(xb.shape[0], -1), index)

    else:
        transpose, untranspose = table.rows_transpose, table.untranspose

        def table_max(table: Tensor, rows: Tensor) -> Tensor:
            return table[:, rows].amax(2)  # (c, rays, H′)

        kernel = torch.compile(table_max, dynamic=False)

        def chunk(xb: Tensor) -> Tensor:
            c = xb.shape[0]
            table = torch.index_select(xb.reshape(c * d, h * w), 1, transpose)
            reduced = kernel(table.view(c, d * w, hp), rows)
            return torch.index_select(reduced.reshape(c * views, wp * hp), 1, untranspose).view(
                c, views, hp, wp
            )

    def render(volumes: Tensor) -> Tensor:
        batch = volumes.shape[0]
        step = renderer.chunk_size(batch, volumes.device)
        out = volumes.new_empty(batch, views, hp, wp)
        for first in range(0, batch, step):
            out[first : first + step] = chunk(volumes[first : first + step])
        return out

    return render


def compiled_blob_sum(
    texture: ClusteredLumpy,
) -> Callable[[list[tuple[Tensor, Tensor]]], Tensor]:
    """:meth:`~torchstereo.volumes.ClusteredLumpy.evaluate` (no tail cut) with the blob sum of
    each volume fused by ``torch.compile`` (compiled once for any number of blobs)."""
    alpha, exponent = texture.alpha, texture.beta - 1.0

    def blob_sum(zy: Tensor, zx: Tensor, yx: Tensor, z2: Tensor, yx2: Tensor) -> Tensor:
        form = (zy[:, :, :, None] + zx[:, :, None, :] + yx[:, None]).clamp_min(0)
        r2 = z2[:, :, None, None] + yx2[:, None]
        if exponent == -0.5:
            scaled = form / r2.sqrt()
        else:
            scaled = form * r2.pow(exponent)
        return torch.exp((-alpha * scaled.sqrt()).clamp_min(-69.0)).sum(0)

    kernel = torch.compile(blob_sum, dynamic=True)

    def evaluate(blobs: list[tuple[Tensor, Tensor]]) -> Tensor:
        out = torch.zeros((len(blobs), *texture.shape), dtype=torch.float32)
        for b, (positions, rotations) in enumerate(blobs):
            if positions.shape[0]:
                t = _difference_tables(texture, positions.to(torch.float64), rotations)
                out[b] = kernel(t.zy, t.zx, t.yx, t.z2, t.yx2)
        if texture.amplitude != 1.0:
            out.mul_(texture.amplitude)
        return out

    return evaluate
