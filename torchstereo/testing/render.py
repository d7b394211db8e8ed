"""Slow, obviously correct references of the renderer, for tests on small volumes.

:func:`render_reference` renders one pixel at a time in plain Python, following the
definitions of :mod:`torchstereo.render.renderer` literally for the exact ("voxels as boxes")
interpolation: it walks each ray with :func:`traverse_reference` (the Amanatides–Woo stepping
itself, one ray at a time) and reduces the voxels hit as the method's entry of
:data:`~torchstereo.render.renderer.RENDERING_METHODS` says: the extremum of their values, or
the sum of their values times the method's weights (chord lengths as path lengths, order 0 the
first voxel hit). The reference of the sampled renderers is the ``grid_sample`` backend.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchstereo.render.methods import rendering_method
from torchstereo.render.rig import Rig
from torchstereo.render.traversal import CHORD_EPS, ray_box


def render_reference(
    volume: Tensor,
    rig: Rig,
    *,
    method: str = "mip",
    alpha: float = 1.0,
    slice_index: int | None = None,
    normalize: bool = False,
) -> Tensor:
    """Render one ``(D, H, W)`` volume exactly: float64 ``(views, H′, W′)``."""
    entry = rendering_method(method)
    if volume.ndim != 3 or tuple(volume.shape) != rig.volume_shape:
        raise ValueError(
            f"volume must have shape (D, H, W) = {rig.volume_shape}, got {tuple(volume.shape)}"
        )
    d, h, w = rig.volume_shape
    hp, wp = rig.image_shape
    flat = volume.to(torch.float64).reshape(-1).tolist()
    if entry.reads_slices:
        ks = range(d) if entry.all_slices else [d // 2 if slice_index is None else slice_index]
        depths = torch.tensor([k + 0.5 - d / 2.0 for k in ks], dtype=torch.float64)
        points = rig.depth_points(depths)  # (C, K, H', W', 3)
        out = torch.zeros(rig.n_cameras * len(depths), hp, wp, dtype=torch.float64)
        for c in range(rig.n_cameras):
            for k in range(len(depths)):
                for j in range(hp):
                    for i in range(wp):
                        x, y, z = (float(a) for a in points[c, k, j, i])
                        px, py, pz = x + w / 2.0, y + h / 2.0, z + d / 2.0
                        if 0 <= px < w and 0 <= py < h and 0 <= pz < d:
                            cell = (math.floor(pz) * h + math.floor(py)) * w + math.floor(px)
                            out[c * len(depths) + k, j, i] = flat[cell]
        return out
    origins, directions = rig.rays()
    out = torch.zeros(rig.n_cameras, hp, wp, dtype=torch.float64)
    for c in range(rig.n_cameras):
        for j in range(hp):
            for i in range(wp):
                hits = traverse_reference(
                    tuple(origins[c, j, i].tolist()), tuple(directions[c, j, i].tolist()), (d, h, w)
                )
                if not hits:
                    continue
                values = [flat[cell] for cell, _ in hits]
                if entry.extremum is not None:
                    out[c, j, i] = entry.extremum.of_values(values)
                    continue
                chords = torch.tensor([[chord for _, chord in hits]], dtype=torch.float64)
                order = torch.arange(len(hits))[None]
                valid = torch.ones_like(order, dtype=torch.bool)
                weights = entry.weights(valid, order, chords, alpha, normalize)[0].tolist()
                out[c, j, i] = sum(v * wt for v, wt in zip(values, weights, strict=True))
    return out


def traverse_reference(
    origin: tuple[float, float, float],
    direction: tuple[float, float, float],
    shape: tuple[int, int, int],
    *,
    eps: float = CHORD_EPS,
) -> list[tuple[int, float]]:
    """Amanatides–Woo stepping for one ray, in plain Python: ``[(flat_index, chord), ...]``.

    Start in the voxel entered at t_enter; repeatedly leave through the nearest face (the
    smallest next-plane time tMax along x, y, z) until t_exit. Same conventions as
    :func:`traverse`.
    """
    d, h, w = shape
    extent = (float(w), float(h), float(d))
    o = torch.tensor([origin], dtype=torch.float64)
    v = torch.tensor([direction], dtype=torch.float64)
    t_enter_t, t_exit_t, hit_t = ray_box(o, v, shape)
    if not bool(hit_t[0]):
        return []
    t_enter, t_exit = float(t_enter_t[0]), float(t_exit_t[0])
    p = [float(origin[a]) + extent[a] / 2.0 for a in range(3)]
    dv = [float(direction[a]) for a in range(3)]
    speed = math.sqrt(sum(c * c for c in dv))
    cell = []
    for a in range(3):
        x = p[a] + t_enter * dv[a]
        i = math.ceil(x) - 1 if dv[a] < 0 else math.floor(x)
        cell.append(min(max(i, 0), int(extent[a]) - 1))

    def t_max(a: int) -> float:
        if dv[a] > 0:
            return (cell[a] + 1 - p[a]) / dv[a]
        if dv[a] < 0:
            return (cell[a] - p[a]) / dv[a]
        return math.inf

    out: list[tuple[int, float]] = []
    t = t_enter
    while True:
        nxt = [t_max(a) for a in range(3)]
        axis = min(range(3), key=lambda a: nxt[a])
        t_next = min(nxt[axis], t_exit)
        chord = (t_next - t) * speed
        if chord > eps:
            out.append(((cell[2] * h + cell[1]) * w + cell[0], chord))
        if t_next >= t_exit:
            return out
        cell[axis] += 1 if dv[axis] > 0 else -1
        if not 0 <= cell[axis] < int(extent[axis]):
            return out
        t = t_next
