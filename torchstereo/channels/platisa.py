"""The volumetric channelized Hotelling observers of Platiša et al. (JOSA A 28:1145, 2011).

The paper (Section 2) places its observers beside the CHOs of Platiša et al. [9]: the
single-slice ssCHO, three multi-slice msCHOs (a, b, c) and the volumetric vCHO. All of them
read a volume slice by slice — here ``Tensor[B, D, H, W]``, i.e. images whose views are the
D slices (the renderer's ``"volume"`` method, the paper's Ideal3D layout, Eq. 5; a central
slab of slices with ``roi=[slices, rows, cols]``) — and differ in how channels cover the
volume. The multi-slice designs follow their definitions in Platiša, Goossens, Vansteenkiste,
Badano & Philips, "Channelized Hotelling observers for detection tasks in multi-slice
images", SPIE Medical Imaging 2009 (Image Perception, Observer Performance, and Technology
Assessment), which the JOSA A paper builds on:

- ``"ss"`` (ssCHO): the conventional 2D CHO on the central slice of the signal (the paper's
  Ideal2D uses the middle slice too, Eq. 19); p = n.
- ``"msa"`` (msCHO_a, after Chen et al., IEEE NSS-MIC 2002): a 2D CHO on every slice, with a
  separate template for each slice position, ``w_z = K_zz⁺ Δ_z`` from that slice's channel
  statistics; then a 1D Hotelling observer on the D slice scores ``t_z = w_zᵀ v_z``; p = D.
- ``"msb"`` (msCHO_b): as ``"msa"``, but the same template is applied on all the slices: that
  of the central slice, ``w = K_cc⁺ Δ_c``; p = D. It has the fewest stage-1 parameters,
  consistent with it being the design least affected by the number of training images (JOSA
  A abstract).
- ``"msc"`` (msCHO_c): no scoring at the slice level: one Hotelling observer directly on the
  concatenated channelized slice data ``[v_0, …, v_{D−1}]``; p = n·D. It is the multi-slice
  design that comes closest to the vCHO (JOSA A abstract). ``n_depth_channels=M`` replaces
  the concatenation by M even 1D LG depth functions centred on the signal's slice (separable
  channels ``u_k(y, x)·d_m(z)``, p = n·M): a reduced variant of ours, not one of Platiša's.
- ``"v"`` (vCHO): 3D LG channels (orthonormal in 3D); p = n.

The exact intervals of ``torchstereo.stats`` apply with p = the number of final-stage
outputs (``PlatisaCHO.p``). For ``"msa"`` and ``"msb"`` the stage-1 templates must come
from images independent of those used for the final SNR (train/test), otherwise the final
stage's statistics are not those of fixed channels; the run layer fits them on separate
image streams (``torchstereo.config.PlatisaSpec``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, get_args

import torch
from torch import Tensor

from torchstereo.stats.hotelling import hotelling_form

from .channelizer import Channelizer
from .laguerre_gauss import (
    _center,
    _shape,
    laguerre_gauss_1d,
    laguerre_gauss_2d,
    laguerre_gauss_3d,
)

Design = Literal["ss", "msa", "msb", "msc", "v"]
TwoStageDesign = Literal["msa", "msb"]
#: The five designs, in the order of the module docstring (``torchstereo.config`` and the
#: report read them here; ``conf/channels`` has one option per design).
DESIGNS: tuple[str, ...] = get_args(Design)
#: The two-stage designs, whose slice templates are fitted before the final stage.
TWO_STAGE_DESIGNS: tuple[str, ...] = get_args(TwoStageDesign)


def single_slice_channels(channels: Tensor, n_slices: int, slice_index: int) -> Tensor:
    """Whole-stack channels ``[n, D, H, W]`` that are ``channels [n, H, W]`` on one slice."""
    if not 0 <= slice_index < n_slices:
        raise ValueError(f"slice_index must lie in [0, {n_slices - 1}]; got {slice_index}")
    out = torch.zeros((channels.shape[0], n_slices, *channels.shape[1:]), dtype=channels.dtype)
    out[:, slice_index] = channels
    return out


def separable_channels(channels: Tensor, depth: Tensor) -> Tensor:
    """Separable channels ``[M·n, D, H, W]``: entry ``m·n + k`` is ``depth[m, z]·channels[k]``."""
    if channels.ndim != 3 or depth.ndim != 2:
        raise ValueError("channels must be [n, H, W] and depth channels [M, D]")
    prod = depth[:, None, :, None, None] * channels[None, :, None, :, :]
    return prod.reshape(-1, depth.shape[1], *channels.shape[1:])


def slice_templates(
    delta: Tensor,
    covariance: Tensor,
    *,
    n_channels: int,
    variant: TwoStageDesign,
    slice_index: int | None = None,
    rtol: float | None = None,
    pinv=None,
) -> Tensor:
    """Stage-1 templates ``Tensor[D, n]`` of the msCHO_a / msCHO_b from slice channel moments.

    Args:
        delta: channel mean difference of the per-slice outputs, ``[D·n]`` (slice-major, as a
            per-view :class:`Channelizer` gives them) or ``[D, n]``.
        covariance: their covariance ``[D·n, D·n]``; only the diagonal blocks ``K_zz`` are used.
        n_channels: ``n``.
        variant: ``"msa"`` (``w_z = K_zz⁺Δ_z``) or ``"msb"`` (``w = K_cc⁺Δ_c`` for every z).
        slice_index: the central slice c for ``"msb"`` (default ``D // 2``).
    """
    d = delta.reshape(-1).to(torch.float64)
    n = int(n_channels)
    if n < 1 or d.numel() % n:
        raise ValueError(f"delta has {d.numel()} entries, not a multiple of n_channels={n}")
    n_slices = d.numel() // n
    if tuple(covariance.shape) != (d.numel(), d.numel()):
        raise ValueError(
            f"covariance must be [{d.numel()}, {d.numel()}]; got {tuple(covariance.shape)}"
        )
    cov = covariance.to(torch.float64)
    blocks = cov.reshape(n_slices, n, n_slices, n).diagonal(dim1=0, dim2=2).permute(2, 0, 1)
    d = d.reshape(n_slices, n)
    if variant == "msa":
        return torch.stack([_template(blocks[z], d[z], rtol, pinv) for z in range(n_slices)])
    if variant == "msb":
        c = n_slices // 2 if slice_index is None else int(slice_index)
        if not 0 <= c < n_slices:
            raise ValueError(f"slice_index must lie in [0, {n_slices - 1}]; got {c}")
        return _template(blocks[c], d[c], rtol, pinv).expand(n_slices, n).clone()
    raise ValueError(f"variant must be 'msa' or 'msb'; got {variant!r}")


def _template(covariance: Tensor, delta: Tensor, rtol: float | None, pinv=None) -> Tensor:
    """The Hotelling template ``w = K⁺Δ`` of one slice (Eq. 4, ``torchstereo.stats``)."""
    return hotelling_form(delta, covariance, rtol=rtol, pinv=pinv).template


def template_channels(channels: Tensor, templates: Tensor) -> Tensor:
    """Stage-2 channels ``[D, D, H, W]``: channel z is ``Σ_k w_z,k u_k`` on slice z only."""
    n_slices = templates.shape[0]
    if templates.shape[1] != channels.shape[0]:
        raise ValueError(
            f"templates are [D, {templates.shape[1]}] but there are {channels.shape[0]} channels"
        )
    composite = torch.einsum("zk,khw->zhw", templates.to(torch.float64), channels.double())
    out = torch.zeros((n_slices, n_slices, *channels.shape[1:]), dtype=torch.float64)
    idx = torch.arange(n_slices)
    out[idx, idx] = composite
    return out


class PlatisaCHO:
    """One of the five CHO designs of Platiša et al. 2011 for volumes ``[B, D, H, W]``.

    Args:
        design: ``"ss"``, ``"msa"``, ``"msb"``, ``"msc"`` or ``"v"`` (module docstring).
        n_channels: number of LG channels ``n`` (2D, or 3D for ``"v"``).
        width: LG channel width ``a`` in pixels.
        shape: volume shape ``(D, H, W)`` or an int for a cube.
        n_depth_channels: ``None`` (default): ``"msc"`` concatenates the channel outputs of
            every slice (Platiša's msCHO_c, p = n·D); an int ``M``: ``M`` 1D LG depth
            channels instead (the reduced separable variant, p = n·M).
        depth_width: width of the depth channels in slices (default: ``width``).
        slice_index: the central slice for ``"ss"`` and ``"msb"`` (default ``D // 2``).
        center: signal centre ``(z, y, x)`` in voxel-index units, as ``Gaussian3D``'s
            (default: the cube centre).

    ``stage1`` is the channelizer applied to the images: for ``"ss"``, ``"msc"``, ``"v"`` the
    only stage; for ``"msa"``/``"msb"`` the per-slice 2D channels, whose moments
    :meth:`fit` turns into the final stage.

    Example:
        >>> import torch
        >>> from torchstereo.channels import PlatisaCHO
        >>> cho = PlatisaCHO(design="msc", n_channels=4, width=8.0, shape=16)
        >>> cho.stage1(torch.randn(3, 16, 16, 16)).shape, cho.p
        (torch.Size([3, 64]), 64)
    """

    def __init__(
        self,
        *,
        design: Design,
        n_channels: int,
        width: float,
        shape: int | Sequence[int],
        n_depth_channels: int | None = None,
        depth_width: float | None = None,
        slice_index: int | None = None,
        center: Sequence[float] | None = None,
    ) -> None:
        if design not in DESIGNS:
            raise ValueError(f"design must be one of {DESIGNS}; got {design!r}")
        self.design = design
        self.shape = _shape(shape, 3)
        n_slices, h, w = self.shape
        self.n_channels = int(n_channels)
        self.width = float(width)
        zc, yc, xc = _center(center, self.shape)
        self.slice_index = n_slices // 2 if slice_index is None else int(slice_index)
        if not 0 <= self.slice_index < n_slices:
            raise ValueError(f"slice_index must lie in [0, {n_slices - 1}]; got {slice_index}")
        if design == "v":
            self.channels = laguerre_gauss_3d(
                self.n_channels, self.width, self.shape, center=(zc, yc, xc)
            )
        else:
            self.channels = laguerre_gauss_2d(self.n_channels, self.width, (h, w), center=(yc, xc))
        self.depth_channels: Tensor | None = None
        if design == "ss":
            stage1 = single_slice_channels(self.channels, n_slices, self.slice_index)
        elif design == "msc" and n_depth_channels is not None:
            if int(n_depth_channels) < 1:
                raise ValueError(f"n_depth_channels must be ≥ 1; got {n_depth_channels}")
            self.depth_channels = laguerre_gauss_1d(
                int(n_depth_channels),
                self.width if depth_width is None else float(depth_width),
                n_slices,
                center=zc,
            )
            stage1 = separable_channels(self.channels, self.depth_channels)
        else:  # "msa", "msb", "msc" (per-slice 2D channels) and "v" (3D channels)
            stage1 = self.channels
        self.stage1 = Channelizer(channels=stage1)

    @property
    def needs_training(self) -> bool:
        """True for the two-stage designs (``"msa"``, ``"msb"``)."""
        return self.design in TWO_STAGE_DESIGNS

    @property
    def p(self) -> int:
        """Number of final-stage outputs: the p of the exact intervals."""
        if self.needs_training:
            return self.shape[0]
        return self.stage1.n_outputs(self.shape[0])

    def templates(
        self, delta: Tensor, covariance: Tensor, *, rtol: float | None = None, pinv=None
    ) -> Tensor:
        """Stage-1 slice templates ``[D, n]`` of ``"msa"``/``"msb"`` from stage-1 moments.

        ``delta [D·n]`` and ``covariance [D·n, D·n]`` are the mean difference and covariance
        of ``stage1`` outputs (estimated on training images, or analytic). Each template is
        scaled to unit score variance under its slice covariance ``K_zz``: the Hotelling SNR
        is invariant to it, and the stage-2 covariance is then well scaled, so that the rtol
        of the pseudo-inverse drops only redundant directions.
        """
        if not self.needs_training:
            raise ValueError(f"design {self.design!r} has a single stage; use stage1 directly")
        templates = slice_templates(
            delta,
            covariance,
            n_channels=self.n_channels,
            variant=self.design,  # type: ignore[arg-type]
            slice_index=self.slice_index,
            rtol=rtol,
            pinv=pinv,
        )
        n = self.n_channels
        cov = covariance.to(torch.float64)
        for z in range(templates.shape[0]):
            block = cov[z * n : (z + 1) * n, z * n : (z + 1) * n]
            var = float(templates[z] @ block @ templates[z])
            if var > 0:
                templates[z] = templates[z] / var**0.5
        return templates

    def final_stage(self, templates: Tensor) -> Channelizer:
        """The stage-2 channelizer (D outputs, output z = ``w_zᵀ v_z``) for fitted templates."""
        if not self.needs_training:
            raise ValueError(f"design {self.design!r} has a single stage; use stage1 directly")
        templates = torch.as_tensor(templates, dtype=torch.float64)
        want = (self.shape[0], self.n_channels)
        if tuple(templates.shape) != want:
            raise ValueError(f"templates must have shape {want}; got {tuple(templates.shape)}")
        return Channelizer(channels=template_channels(self.channels, templates))

    def fit(self, delta: Tensor, covariance: Tensor, *, rtol: float = 1e-4) -> Channelizer:
        """Final-stage channelizer of ``"msa"``/``"msb"`` from stage-1 moments
        (:meth:`templates`, then :meth:`final_stage`)."""
        return self.final_stage(self.templates(delta, covariance, rtol=rtol))

    def snr2(self, delta: Tensor, covariance: Tensor, *, rtol: float = 1e-4) -> float:
        """Analytic SNR² of the design for a known signal ``delta [D, H, W]`` and covariance.

        ``covariance`` is the voxel covariance ``[D·H·W, D·H·W]`` (dense or sparse). For the
        two-stage designs the templates are fitted on these same analytic moments.
        """
        if tuple(delta.shape) != self.shape:
            raise ValueError(f"delta must have shape {self.shape}; got {tuple(delta.shape)}")
        dv, kv = self.stage1.moments(delta, covariance)
        if not self.needs_training:
            return hotelling_form(dv, kv, rtol=rtol).t
        final = self.fit(dv, kv, rtol=rtol)
        dt, kt = final.moments(delta, covariance)
        return hotelling_form(dt, kt, rtol=rtol).t
