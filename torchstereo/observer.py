"""The observer: one chain of stages as a ``torch.nn.Module`` (paper Fig. 4, Eq. 7–8, 18–21).

``g = b (+ s) ─► S (render) ─► T (display) ─► ROI ─► readout (channels, internal noise) ─► v``

An observer of the paper (Ideal2D_E/T, Stereo_2D, Stereo_V, Ideal3D) is a choice of these
stages, not a code path of its own (docs/design.md, Pipeline). :class:`Observer` owns them:
``observer.to(device)`` moves every buffer (renderer plans, display tables, channels, the
signal), ``observer(indices, seed=…, cls=…)`` returns the ``(B, p)`` vectors the moments see,
and for linear chains :meth:`Observer.delta` and :meth:`Observer.covariance` give Δ and
K = T A K_b Aᵀ Tᵀ analytically. What the chain can do is read from each stage's declared
capabilities (:mod:`torchstereo.stages`).

Example:
    >>> from torchstereo import compose
    >>> observer = Observer.from_config(compose(["size=8", "render.beta=10"]))
    >>> observer(range(4), seed=0, cls="present").shape
    torch.Size([4, 128])
"""

from __future__ import annotations

import math
from typing import Any

import torch
from omegaconf import DictConfig
from torch import Tensor, nn

from torchstereo.config import TRAINING_STREAMS, ConfigError, instantiate_node
from torchstereo.volumes._parallel import parallel_chunks, volume_threads

#: Random class stream of each image class (docs/design.md, Reproducibility).
CLASS_STREAMS = {"absent": 0, "present": 1}
#: The streams on which the random stages (display, internal noise) draw for the test images
#: of given images: apart from the training images' streams (0 to 3), so that a test image's
#: noise is independent of any training image's.
TEST_PART_STREAMS = {"absent": 4, "present": 5}


class Observer(nn.Module):
    """One observer's chain: background, signal, S, T, region of interest and readout.

    Args:
        name: the observer's name (``Stereo_V``, …).
        background: a :class:`~torchstereo.stages.BackgroundStage`.
        signal: a :class:`~torchstereo.stages.SignalStage` (its amplitude in data units).
        renderer: S, a :class:`~torchstereo.stages.RendererStage` (an ``nn.Module``).
        display: T, a :class:`~torchstereo.stages.DisplayStage` (an ``nn.Module``).
        roi: region of interest ``(views, rows, cols)``, or ``None`` for all of it.
        roi_center: ``(row, col)`` of each view where the region of interest is centred (a
            lesion's location), or ``None`` for the centre of the view.
        channels: the channel readout U (``Channelizer``), or ``None`` for the pixels.
        internal_noise: noise added to the channel outputs (``InternalNoise``), or ``None``.
        trainable: a two-stage volumetric CHO (``PlatisaCHO``) whose final stage
            :meth:`fit_readout` fits; ``channels`` is its first stage until then, and the
            observer streams only through :meth:`training_observer`.
        class_streams: random stream of each class (0 and 1; template training uses others).
            A source of given images serves its images by part, not by stream: the streams
            are then only those on which the random stages (display, internal noise) draw.
        part: the part of a source of given images the chain reads (``"train"`` or
            ``"test"``; ``background.parts``); ``None`` (the default) reads ``"train"`` from
            such a source and draws a simulated background's images from the class streams.

    Shapes: ``forward`` returns float ``(B, p_accumulated)``; :meth:`delta` is float64 ``(p,)``
    and :meth:`covariance` float64 ``(p, p)``, both on the observer's device.
    """

    def __init__(
        self,
        *,
        name: str,
        background: Any,
        signal: Any,
        renderer: nn.Module,
        display: nn.Module,
        roi: tuple[int, int, int] | None = None,
        roi_center: tuple[float, float] | None = None,
        channels: nn.Module | None = None,
        internal_noise: nn.Module | None = None,
        trainable: Any = None,
        class_streams: dict[str, int] | None = None,
        part: str | None = None,
    ) -> None:
        super().__init__()
        parts = getattr(background, "parts", None)
        if parts is None and part is not None:
            raise ValueError(f"part={part!r}: the background has no parts (it is simulated)")
        if parts is not None and part is None:
            part = "train"
        if parts is not None and part not in parts:
            raise ValueError(f"part must be one of {tuple(parts)}, got {part!r}")
        #: The part of the source of given images read (``None``: a simulated background).
        self.part = part
        self.name = str(name)
        self.background = background
        self.signal = signal
        self.renderer = renderer
        self.display = display
        self.channels = channels
        self.internal_noise = internal_noise
        self.trainable = trainable
        self.class_streams = dict(class_streams or CLASS_STREAMS)
        self.full_views = tuple(renderer.output_shape(tuple(background.shape)))
        self.roi = roi
        self.roi_center = None if roi_center is None else tuple(float(c) for c in roi_center)
        if self.roi_center is not None:
            if roi is None:
                raise ConfigError("roi_center needs a region of interest (roi=…) to place")
            roi_starts(roi, self.full_views, self.roi_center)  # refused here if it leaves
        views, height, width = roi if roi is not None else self.full_views
        self.views, self.image_shape = int(views), (int(height), int(width))
        self.register_buffer("_anchor", torch.empty(0), persistent=False)
        values = signal.volume() if signal.space == "volume" else signal.image(self.full_views[1:])
        self.register_buffer("signal_values", values, persistent=False)
        self._delta: Tensor | None = None
        self._distinct_voxels: bool | None = None
        #: The fitted slice templates of a two-stage readout (``None`` otherwise).
        self.slice_templates: Tensor | None = None
        #: The channel spec the readout was built from (``None``: the pixels, or a readout
        #: built beforehand); a two-stage design's training pass reads its ``n_train``.
        self.readout_spec: Any = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg: DictConfig, **stage_overrides: Any) -> Observer:
        """Instantiate every stage of ``cfg`` (Hydra nodes) and check that they fit together.

        ``stage_overrides`` replaces an instantiated stage (e.g. ``renderer=`` to share one
        between the points of a grid, ``channels=`` for a readout fitted beforehand). Raises
        :class:`ConfigError` before any work.
        """
        stages = {
            "background": lambda: instantiate_node(cfg.background),
            "signal": lambda: instantiate_node(cfg.signal),
            "renderer": lambda: instantiate_node(cfg.render),
            "display": lambda: instantiate_node(cfg.display),
        }
        built = {key: stage_overrides.get(key) or make() for key, make in stages.items()}
        readout = stage_overrides.get("channels")  # a readout fitted beforehand (NPWE)
        if readout is None and cfg.get("channels") is not None:
            readout = instantiate_node(cfg.channels)
            if getattr(readout, "width", None) == "auto":
                readout = readout.for_signal(variance=_signal_variance(cfg))
        return cls.from_stages(
            name=str(cfg.observer.name),
            roi=cfg.get("roi"),
            roi_center=cfg.get("roi_center"),
            class_streams=class_streams(cfg),
            readout=readout,
            **built,
        )

    @classmethod
    def from_stages(
        cls,
        *,
        name: str,
        background: Any,
        signal: Any,
        renderer: nn.Module,
        display: nn.Module,
        readout: Any = None,
        roi: Any = None,
        roi_center: Any = None,
        class_streams: dict[str, int] | None = None,
    ) -> Observer:
        """The observer of built stages and a typed readout, checked to fit together: what
        :meth:`from_config` makes of a configuration's nodes, and what ``observe()`` builds
        from its arguments without one.

        ``readout``: ``None`` (the pixels), a channel spec (:class:`~torchstereo.config.
        ChannelSpec`, :class:`~torchstereo.config.PlatisaSpec`; built here for the region of
        interest, a two-stage design left to train) or a built readout module (a fitted
        template such as the NPWE's). ``roi``: ``None``, ``n`` or ``[rows, cols]`` (``[slices,
        rows, cols]`` when the views are slices); ``roi_center``: ``None`` or ``(row, col)``.
        Raises :class:`ConfigError` before any work.
        """
        if hasattr(signal, "bind"):  # a signal shaped like the given images
            signal = signal.bind(tuple(background.shape))
        full = renderer.output_shape(tuple(background.shape))
        region = region_of_interest(roi, full, renderer.views_are_slices)
        if readout is None:
            stages: dict[str, Any] = {}
        elif isinstance(readout, nn.Module):
            stages = {"channels": readout}
        else:
            stages = _readout(readout, renderer, region or full)
        observer = cls(
            name=name,
            background=background,
            signal=signal,
            renderer=renderer,
            display=display,
            roi=region,
            roi_center=_roi_center(roi_center),
            class_streams=class_streams,
            **stages,
        )
        observer.readout_spec = None if isinstance(readout, nn.Module) else readout
        return observer

    def training_observer(self) -> Observer:
        """The first stage of a two-stage CHO on the training streams, sharing every stage."""
        if self.trainable is None:
            raise ValueError(f"{self.name} has no readout to train")
        return self.on_streams(TRAINING_STREAMS, internal_noise=False)

    def on_part(self, name: str) -> Observer:
        """The same chain, sharing every stage, on part ``name`` of a source of given images
        (``"test"``: the images the template scores), its random stages drawing on that part's
        streams (:data:`TEST_PART_STREAMS` for the test images)."""
        streams = TEST_PART_STREAMS if name == "test" else CLASS_STREAMS
        return self._sharing(tuple(streams.values()), part=name)

    def on_streams(self, streams: tuple[int, int], *, internal_noise: bool = True) -> Observer:
        """The same chain, sharing every stage, on other class streams (absent, present), e.g.
        for template training; given images stay on the observer's part. ``internal_noise=False``
        leaves the channel noise out (a first stage has none)."""
        return self._sharing(streams, part=self.part, internal_noise=internal_noise)

    def _sharing(
        self, streams: tuple[int, int], *, part: str | None, internal_noise: bool = True
    ) -> Observer:
        sharing = Observer(
            name=self.name,
            background=self.background,
            signal=self.signal,
            renderer=self.renderer,
            display=self.display,
            roi=self.roi,
            roi_center=self.roi_center,
            channels=self.channels,
            internal_noise=self.internal_noise if internal_noise else None,
            class_streams=dict(zip(CLASS_STREAMS, streams)),
            part=part,
        ).to(self.device)
        sharing.readout_spec = self.readout_spec
        return sharing

    def fit_readout(self, delta: Tensor, covariance: Tensor, *, pinv=None) -> Tensor:
        """Fit the final stage of a two-stage CHO from first-stage moments; returns the slice
        templates ``w_z = K_zz⁺Δ_z`` (Platiša et al. 2011), the pseudo-inverse by the rule
        ``pinv`` (``torchstereo.stats.PinvRule``; default the structural rank)."""
        templates = self.trainable.templates(delta.cpu(), covariance.cpu(), pinv=pinv)
        self.channels = self.trainable.final_stage(templates).to(self.device)
        self.trainable = None
        self._delta = None
        self.slice_templates = templates
        return templates

    # ------------------------------------------------------------------ capabilities
    @property
    def device(self) -> torch.device:
        return self._anchor.device

    @property
    def content_fingerprint(self) -> str | None:
        """A hash of the data the stages read (stored volumes or images, a measured display map,
        a known Δ given as values), or ``None`` when the config describes every stage."""
        parts = [
            self.background.content_fingerprint,
            self.display.content_fingerprint,
            self.signal.content_fingerprint,
        ]
        return ",".join(part for part in parts if part) or None

    @property
    def needs_training(self) -> bool:
        """A two-stage readout whose final stage is not fitted yet."""
        return self.trainable is not None

    @property
    def p(self) -> int:
        """Length of the data vector: pixels of all views, or the readout's outputs."""
        if self.trainable is not None:
            return int(self.trainable.p)
        if self.channels is not None:
            return int(self.channels.n_outputs(self.views))
        return self.views * self.image_shape[0] * self.image_shape[1]

    @property
    def views_identical(self) -> bool:
        """The displayed views are equal pixel for pixel (β = 0 stereo, T treats them alike,
        no independent noise per view): their moments are accumulated for one view."""
        return bool(
            self.renderer.views_identical
            and self.display.preserves_identical_views
            and self.internal_noise is None
        )

    @property
    def accumulated_views(self) -> int:
        return 1 if self.views_identical else self.views

    @property
    def p_accumulated(self) -> int:
        """Length of the vectors that :meth:`forward` returns (one view when identical)."""
        return self.p if not self.views_identical else self.p // self.views

    @property
    def is_linear(self) -> bool:
        """S and T are linear, so the data are a linear map of the voxels (A K Aᵀ applies)."""
        return bool(self.renderer.is_linear and self.display.is_linear)

    @property
    def gaussian_data(self) -> bool:
        """The data vectors are Gaussian: white-noise voxels through a linear S and T, with
        linear channels and Gaussian internal noise (the exact intervals hold); simulated
        lumps, a non-linear stage or stored images are not."""
        simulated = getattr(self.background, "parts", None) is None
        return bool(simulated and self.background.white_variance is not None and self.is_linear)

    @property
    def knows_delta(self) -> bool:
        """Δ = T S s is known without sampling: the signal passes through linear stages only."""
        through_s = self.signal.space == "image" or self.renderer.is_linear
        return bool(self.signal.known and through_s and self.display.is_linear)

    @property
    def white_voxel_variance(self) -> float | None:
        """σ² when the displayed pixels are iid N(·, σ²): white voxels, each pixel a different
        voxel (:meth:`reads_distinct_voxels`) and T = I. Channels then see K = σ²UᵀU."""
        variance = self.background.white_variance
        if variance is None or not self.display.is_identity or not self.reads_distinct_voxels():
            return None
        return float(variance)

    def reads_distinct_voxels(self) -> bool:
        """S is a partial identity: every pixel reads one voxel with weight 1 and no two pixels
        read the same voxel. A voxel-selecting S can miss it (two cameras, Ω1 > 1, or pixels
        whose point lies outside the cube), so the matrix is checked once."""
        if self._distinct_voxels is None:
            self._distinct_voxels = False
            if self.renderer.selects_voxels:
                matrix = self.renderer.matrix().coalesce()
                rows, voxels = matrix.indices()
                self._distinct_voxels = bool(
                    rows.numel() == matrix.shape[0]
                    and rows.unique().numel() == rows.numel()
                    and voxels.unique().numel() == voxels.numel()
                    and bool((matrix.values() == 1).all())
                )
        return self._distinct_voxels

    @property
    def white_data_variance(self) -> float | None:
        """σ² when the data vector itself has K = σ²I (:attr:`white_voxel_variance`, no
        channels)."""
        return self.white_voxel_variance if self.channels is None else None

    # ------------------------------------------------------------------ the chain
    def sample(self, indices, seed: int, cls: str, *, out: Tensor | None = None) -> Tensor:
        """Background volumes ``(B, D, H, W)`` of class ``cls`` on the observer's device: drawn
        from the class's stream, or images ``indices`` of the observer's :attr:`part` of given
        images."""
        if self.part is not None:
            return self.background.part(self.part, cls).sample(indices, device=self.device, out=out)
        stream = self.class_streams[cls]
        return self.background.sample(indices, seed, stream=stream, device=self.device, out=out)

    def render(self, volumes: Tensor, cls: str, *, out: Tensor | None = None) -> Tensor:
        """S, with the signal added in its space for the signal-present class (unless the
        images hold it already: ``signal.added`` is False). ``out``: a buffer shaped like
        ``volumes`` for ``volumes + s`` (a run reuses one instead of a fresh batch of pages)."""
        present = cls == "present" and self.signal.added
        if present and self.signal.space == "volume":
            volumes = torch.add(volumes, self.signal_values, out=out)
        identity = getattr(self.renderer, "is_identity", False)
        views = volumes if identity else render_batch(self.renderer, volumes)
        if present and self.signal.space == "image":
            views = views + self.signal_values
        return views

    def show(self, views: Tensor, indices, seed: int, cls: str) -> Tensor:
        """T, then the region of interest: the displayed views ``(B, views, H, W)``."""
        stream = self.class_streams[cls]
        shown = self.display(views, indices=indices, seed=seed, stream=stream)
        return crop(shown, self.roi, self.roi_center)

    def readout(self, views: Tensor, indices, seed: int, cls: str) -> Tensor:
        """The vectors ``(B, p_accumulated)`` of displayed views: pixels or channel outputs."""
        views = views[:, : self.accumulated_views]
        if self.channels is None:
            return views.reshape(len(views), -1)
        outputs = self.channels(views)
        if self.internal_noise is not None:
            stream = self.class_streams[cls]
            outputs = self.internal_noise(outputs, indices=indices, seed=seed, stream=stream)
        return outputs

    def vectors(
        self, volumes: Tensor, indices, seed: int, cls: str, *, out: Tensor | None = None,
        hook=None,
    ) -> Tensor:  # fmt: skip
        """The chain after sampling: S (with the signal), T and the region of interest, then
        the readout, for ``volumes`` (the images ``indices`` of class ``cls``): the
        ``(B, p_accumulated)`` vectors the moments see. Every pass (the run's, template
        training, test scoring, :meth:`forward`) goes through here.

        ``out``: a buffer for ``volumes + s`` (:meth:`render`). ``hook(stage, tensor)``, if
        given, is called after ``"render"``, ``"display"`` and ``"readout"`` with that stage's
        output (the loop times the stages and keeps sample images with it).
        """
        views = self.render(volumes, cls, out=out)
        if hook is not None:
            hook("render", views)
        shown = self.show(views, indices, seed, cls)
        if hook is not None:
            hook("display", shown)
        vectors = self.readout(shown, indices, seed, cls)
        if hook is not None:
            hook("readout", vectors)
        return vectors

    def forward(self, indices, *, seed: int, cls: str = "absent") -> Tensor:
        """The data vectors of images ``indices`` of class ``cls``: ``(B, p_accumulated)``."""
        if cls not in self.class_streams:
            raise ValueError(f"cls must be one of {tuple(self.class_streams)}, got {cls!r}")
        if self.needs_training:
            raise ValueError(f"{self.name}: fit the two-stage readout first (fit_readout)")
        return self.vectors(self.sample(indices, seed, cls), indices, seed, cls)

    # ------------------------------------------------------------------ image space
    def channel_matrix(self) -> Tensor | None:
        """The readout's channel matrix U, dense float64 ``(views·H·W, p)`` on the CPU (the
        vectors are ``Uᵀ vec(L)``), or ``None`` for the pixels or a readout without one."""
        matrix = getattr(self.channels, "matrix", None)
        if self.channels is None or matrix is None:
            return None
        u = matrix((self.views, *self.image_shape))
        return (u.to_dense() if u.is_sparse else u).double().cpu()

    def template_image(self, template) -> Tensor | None:
        """A template over the data vector in image space, ``(views, H, W)`` float64: ``U w``
        through the channels, or w itself over the pixels; ``None`` where the readout has no
        channel matrix."""
        w = torch.as_tensor(template, dtype=torch.float64).reshape(-1).cpu()
        shape = (self.views, *self.image_shape)
        if self.channels is None:
            return w.reshape(shape)
        u = self.channel_matrix()
        return None if u is None else (u @ w).reshape(shape)

    # ------------------------------------------------------------------ analytic moments
    def delta(self) -> Tensor:
        """Δ = U T S s (docs/design.md, Statistics 1–2), float64 ``(p,)``; computed once."""
        if not self.knows_delta:
            raise ValueError(f"{self.name}: Δ is not known through a non-linear S or T")
        if self._delta is None or self._delta.device != self.device:
            if self.signal.space == "volume":
                views = self.renderer(self.signal_values[None])
            else:
                views = self.signal_values.expand(1, *self.full_views).contiguous()
            views = crop(self.display(views), self.roi, self.roi_center)
            vector = views.reshape(1, -1) if self.channels is None else self.channels(views)
            self._delta = vector.reshape(-1).double()
        return self._delta

    def covariance(self, voxel_covariance: Tensor | None = None) -> Tensor:
        """K = Uᵀ T A K_b Aᵀ Tᵀ U (+ internal noise), float64 ``(p, p)`` (Eq. 24 known).

        Only the voxels that some pixel reads enter K_b, so a slice renderer needs a 1024-voxel
        covariance, not the 32,768-voxel one; for white voxels seen through a voxel-selecting S
        and T = I the pixel covariance is σ²I and the channels see σ²UᵀU.
        ``voxel_covariance``: the background's full ``(D·H·W, D·H·W)`` K_b, when it is already
        at hand (several renderers of one background), instead of asking the background.
        """
        if not self.is_linear or not self.background.has_analytic_covariance:
            raise ValueError(
                f"{self.name}: the covariance is analytic only for a linear S and T and a "
                "background with a closed-form covariance"
            )
        pixel_shape = (self.views, *self.image_shape)
        if self.channels is not None and self.white_voxel_variance is not None:
            channels = self.channels.matrix(pixel_shape).double()
            covariance = self.white_voxel_variance * (channels.T @ channels)
        else:
            covariance = self._pixel_covariance(voxel_covariance)
            if not self.display.is_identity:
                t = self.display.matrix(pixel_shape).to_dense().double()
                covariance = t @ covariance @ t.T
            if self.channels is not None:
                u = self.channels.matrix(pixel_shape).to_dense().double()
                covariance = u.T @ covariance @ u
        if self.internal_noise is not None:
            covariance = covariance + torch.diag(self.internal_noise.std.double().cpu() ** 2)
        return covariance.to(self.device)

    def read_voxel_count(self) -> int:
        """Voxels that some pixel of the region of interest reads (the size of K_b needed)."""
        return int(torch.unique(self._read_matrix().indices()[1]).numel())

    def _read_matrix(self) -> Tensor:
        """The rows of A (sparse) that the region of interest keeps."""
        matrix = self.renderer.matrix().coalesce().cpu()
        index = torch.arange(math.prod(self.full_views)).reshape(self.full_views)
        rows = crop(index, self.roi, self.roi_center).reshape(-1)
        return torch.index_select(matrix, 0, rows).coalesce()

    def _pixel_covariance(self, voxel_covariance: Tensor | None) -> Tensor:
        """A K_b Aᵀ over the region of interest, from the voxels the pixels read."""
        picked = self._read_matrix()
        voxels, columns = torch.unique(picked.indices()[1], return_inverse=True)
        a = torch.zeros(picked.shape[0], voxels.numel(), dtype=torch.float64)
        a.index_put_((picked.indices()[0], columns), picked.values().double(), accumulate=True)
        if voxel_covariance is None:
            k_voxels = self.background.covariance(voxels)
        else:
            k_voxels = voxel_covariance.index_select(0, voxels).index_select(1, voxels).double()
        return a @ k_voxels @ a.T

    def extra_repr(self) -> str:
        return (
            f"name={self.name!r}, p={self.p}, views={self.views}, image_shape={self.image_shape}, "
            f"views_identical={self.views_identical}, linear={self.is_linear}"
        )


def class_streams(cfg: DictConfig) -> dict[str, int]:
    """Random stream of each image class: 0 and 1, or ``cfg.class_streams``."""
    streams = cfg.get("class_streams")
    if streams is None:
        return dict(CLASS_STREAMS)
    values = list(streams)
    if (
        len(values) != 2
        or any(not isinstance(v, int) or isinstance(v, bool) or v < 0 for v in values)
        or values[0] == values[1]
    ):
        raise ConfigError(f"class_streams must be two different integers >= 0, got {streams!r}")
    return dict(zip(CLASS_STREAMS, values))


def _readout(spec: Any, renderer: Any, shape: tuple[int, int, int]) -> dict[str, Any]:
    """The channels (or the untrained two-stage CHO) and internal noise of a channel spec."""
    if spec.reads_slices and not renderer.views_are_slices:
        raise ConfigError(
            f"channels.design={spec.design} (Platiša et al.) reads the volume slice by slice: "
            f"it needs render=volume, got render.method={renderer.method}"
        )
    views, image_shape = shape[0], tuple(shape[1:])
    if spec.needs_training and spec.templates is None:
        trainable = spec.observer(views, image_shape)
        return {
            "trainable": trainable,
            "channels": spec.first_stage(views, image_shape),
            "internal_noise": spec.internal_noise(trainable.p),
        }
    channels = spec.build(views, image_shape)
    return {"channels": channels, "internal_noise": spec.internal_noise(channels.n_outputs(views))}


def _signal_variance(cfg: DictConfig) -> float:
    """The variance (pixels², voxel = pixel) of the run's Gaussian signal, from which
    ``channels.width=auto`` takes the channel width (LCD_CT's rule: ⅔ of the diameter)."""
    signal = cfg.get("signal") or {}
    variance = signal.get("variance") if hasattr(signal, "get") else None
    given = (cfg.get("images") or {}).get("signal") if cfg.get("images") else None
    if variance is None and hasattr(given, "get"):
        variance = given.get("variance")
    return auto_width_variance(variance)


def auto_width_variance(variance: Any) -> float:
    """``variance`` as the signal size ``channels.width=auto`` needs, or one line saying why
    this run has none."""
    if variance is None:
        raise ConfigError(
            "channels.width=auto takes the width from the signal's size, but this run's signal "
            "has no variance (a given signal image or Δ estimated from the classes): set "
            "channels.width in pixels"
        )
    return float(variance)


def _roi_center(center: Any) -> tuple[float, float] | None:
    """``roi_center`` of the config: null, or [row, col] of finite numbers."""
    if center is None:
        return None
    try:
        values = tuple(float(c) for c in center)
    except (TypeError, ValueError):
        values = ()
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"roi_center must be null or [row, col] in pixels, got {center!r}")
    return values


def region_of_interest(
    roi: Any, shape: tuple[int, int, int], slices: bool
) -> tuple[int, int, int] | None:
    """Central region of interest as (views, rows, columns), or ``None`` for everything.

    ``roi: n`` keeps the central n × n pixels of every view, and when the views are the
    volume's slices (Ideal3D) the central n slices too: a central n³ sub-cube. ``[rows, cols]``
    or, for slices, ``[slices, rows, cols]`` give each extent.
    """
    if roi is None:
        return None
    if isinstance(roi, int):
        values = (roi if slices else shape[0], roi, roi)
    else:
        values = tuple(int(r) for r in roi)
        if len(values) == 2:
            values = (shape[0], *values)
        elif len(values) != 3 or not slices:
            raise ConfigError(
                f"roi must be an int or [rows, cols] (or [slices, rows, cols] for "
                f"render.method=volume), got {roi!r}"
            )
    if not all(1 <= v <= s for v, s in zip(values, shape)):
        raise ConfigError(f"roi {roi!r} must lie within the rendered (views, rows, cols) {shape}")
    return values


def crop(
    views: Tensor, roi: tuple[int, int, int] | None, center: tuple[float, float] | None = None
) -> Tensor:
    """The ``roi`` of ``(..., views, H, W)``: central, or centred at pixel ``center`` =
    (row, col) of each view (:func:`roi_starts`)."""
    if roi is None:
        return views
    starts = roi_starts(roi, tuple(views.shape[-3:]), center)
    slices = [slice(start, start + extent) for start, extent in zip(starts, roi)]
    return views[(..., *slices)]


def roi_starts(
    roi: tuple[int, int, int], shape: tuple[int, int, int], center: tuple[float, float] | None
) -> tuple[int, int, int]:
    """First (view, row, col) of a region of interest ``roi`` in views of ``shape``: central,
    or with its middle pixel at ``center`` = (row, col) (a half-integer centre of an even
    extent falls between pixels; it is rounded to the nearest start)."""
    starts = [(size - extent) // 2 for extent, size in zip(roi, shape)]
    if center is not None:
        for axis, c in ((1, center[0]), (2, center[1])):
            start = int(math.floor(float(c) - (roi[axis] - 1) / 2 + 0.5))
            if not 0 <= start <= shape[axis] - roi[axis]:
                raise ConfigError(
                    f"roi_center {tuple(center)}: a {roi[1]} x {roi[2]} region of interest "
                    f"centred there leaves the {shape[1]} x {shape[2]} image"
                )
            starts[axis] = start
    return tuple(starts)


#: Fewest volumes per CPU thread when :func:`render_batch` splits a batch.
RENDER_MIN_PER_THREAD = 32


def render_batch(renderer: nn.Module, volumes: Tensor) -> Tensor:
    """``renderer(volumes)`` as the run loop computes it.

    On the CPU the batch is split between the CPU threads in contiguous ranges, each rendered
    with one intra-op thread, as the backgrounds sample their volumes
    (:func:`torchstereo.volumes._parallel.parallel_chunks`); the images are the same bit for
    bit. The plan renderer's gathers are memory-bound and meet at an OpenMP barrier after every
    operator, so single-threaded halves of a batch render faster than one call with two threads,
    and far faster on a machine where another process keeps a core busy (docs/RESULTS.md,
    "Measurements behind the code's choices"). Other devices, and volumes that need gradients,
    render in one call.
    """
    if volumes.device.type != "cpu" or (volumes.requires_grad and torch.is_grad_enabled()):
        return renderer(volumes)
    with volume_threads():
        parts = parallel_chunks(
            lambda lo, hi: renderer(volumes[lo:hi]),
            len(volumes),
            min_per_worker=RENDER_MIN_PER_THREAD,
        )
    return parts[0] if len(parts) == 1 else torch.cat(parts)
