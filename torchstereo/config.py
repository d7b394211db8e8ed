"""Factories that Hydra instantiates, and the checks that run before any work.

Every config node under ``conf/`` names a ``_target_`` in this module (or a torchstereo class
directly), so a config is a description of the pipeline stages (docs/design.md, Pipeline):
volumes → S (render) → T (display) → moments → estimator. An *observer* (paper Eq. 18–21, 28) is
a choice of these stages, never a separate code path.

Config mistakes raise :class:`ConfigError` (a ``ValueError``) with a readable message before any
image is generated.
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from torchstereo.errors import ConfigError

if TYPE_CHECKING:  # torch and the stages load on first use: help and a refused config skip them
    import torch

#: The package the Hydra configs install as (``conf/`` of the checkout, see pyproject.toml).
CONF_PACKAGE = "torchstereo.conf"
#: Hydra's search path of the packaged configs, for ``@hydra.main`` and the compose API.
CONFIG_PATH = f"pkg://{CONF_PACKAGE}"
INTERVALS = ("auto", "exact", "influence")
SIGNAL_KINDS = ("gaussian3d", "gaussian2d")
SIGNAL_UNITS = ("display", "data")

#: Top-level keys that change how a run is executed or logged, never its numbers beyond
#: floating-point round-off. The run fingerprint (``torchstereo.engine.outputs.fingerprint``,
#: which decides whether a run folder's finished result or checkpoint belongs to a
#: configuration) is the hash of the configuration without these keys, so switching them
#: resumes or reuses a run. The device and process layout (``fabric``) is among them: a
#: checkpoint also records the number of processes, and is only resumed with the same number.
#: ``hydra.job.config.override_dirname.exclude_keys`` in ``conf/config.yaml`` lists exactly
#: these keys (and the sub-keys of ``fabric``), so every key that enters the fingerprint also
#: enters a command-line run's folder name (``tests/test_config_constants.py``). Changing this
#: tuple changes every fingerprint: finished runs would then be refused as another
#: configuration.
NON_SEMANTIC_KEYS = (
    "force",
    "resume",
    "tensorboard",
    "output_dir",
    "progress",
    "log_every",
    "checkpoint_every",
    "keep_checkpoints",
    "max_memory_gb",
    "max_covariance_gb",
    "fabric",
)

#: Keys inside a group that change how a run is executed, never its pixels: where ray plans
#: are kept across runs (``render.plan_cache``). Left out of the fingerprint and of folder
#: names like :data:`NON_SEMANTIC_KEYS`. (Which of the equal gathers renders exact MIP is the
#: renderer's own choice, ``Renderer(mip_taps=...)``, not a key of the configs.)
NON_SEMANTIC_SUBKEYS = ("render.plan_cache",)

#: Semantic keys added after runs were made without them, with the value that gives those
#: runs' numbers: at that value a key is left out of the fingerprint, so that the finished
#: runs and checkpoints of earlier configurations are still found (any other value enters it).
SEMANTIC_DEFAULTS = {"background.rng": "mt19937"}


def is_non_semantic(key: str) -> bool:
    """Whether the dotted config ``key`` (an override's, ``+``/``~`` allowed) only changes how a
    run is executed or logged: a :data:`NON_SEMANTIC_KEYS` key or one below it, or one of
    :data:`NON_SEMANTIC_SUBKEYS`."""
    key = key.lstrip("+~")
    return key.split(".", 1)[0] in NON_SEMANTIC_KEYS or key in NON_SEMANTIC_SUBKEYS


def semantic_container(cfg: Any) -> dict:
    """The resolved configuration as a dict without the keys of :func:`is_non_semantic`."""
    from omegaconf import OmegaConf

    container = OmegaConf.to_container(cfg, resolve=True)
    for key in NON_SEMANTIC_KEYS:
        container.pop(key, None)
    for key in NON_SEMANTIC_SUBKEYS:
        group, leaf = key.rsplit(".", 1)
        node = container.get(group)
        if isinstance(node, dict):
            node.pop(leaf, None)
    for key, value in SEMANTIC_DEFAULTS.items():
        group, leaf = key.rsplit(".", 1)
        node = container.get(group)
        if isinstance(node, dict) and leaf in node and node[leaf] == value:
            del node[leaf]
    return container


def sweep_name(overrides: Sequence[str]) -> str:
    """The folder name of a ``-m`` sweep: its command-line overrides without the keys of
    :func:`is_non_semantic`, sorted, so that the same sweep finds its folder again."""
    return run_folder_name(overrides) or "default"


#: Longest part of a run folder's name that is kept as it is, and longest name (characters).
NAME_PART_MAX, NAME_MAX = 64, 200


def run_folder_name(overrides: Sequence[str]) -> str:
    """The folder name of one run: its command-line overrides without the keys of
    :func:`is_non_semantic`, sorted and joined by commas (Hydra's ``override_dirname``), made
    short and portable by one rule for every key: a value holding a path contributes its file
    name and a digest of the whole path (``images.absent=x.npy~1a2b3c``: no nested folders
    from an absolute path), a part longer than :data:`NAME_PART_MAX` characters keeps its
    start and a digest, and so does a whole name longer than :data:`NAME_MAX`."""
    parts = []
    for line in sorted(str(o) for o in overrides):
        key, sep, value = line.partition("=")
        if is_non_semantic(key):
            continue
        if "/" in value or "\\" in value:
            tail = value.replace("\\", "/").rstrip("/").rsplit("/", 1)[-1]
            value = f"{tail}~{_digest(value, 6)}"
        part = f"{key}{sep}{value}"
        if len(part) > NAME_PART_MAX:
            part = f"{part[: NAME_PART_MAX - 9]}~{_digest(line, 8)}"
        parts.append(part)
    name = ",".join(parts)
    if len(name) > NAME_MAX:
        name = f"{name[: NAME_MAX - 13]}~{_digest(name, 12)}"
    return name


def _digest(text: str, length: int) -> str:
    import hashlib

    return hashlib.sha256(text.encode()).hexdigest()[:length]


def _register_resolvers() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("torchstereo_sweep_name"):
        OmegaConf.register_new_resolver("torchstereo_sweep_name", sweep_name)
    if not OmegaConf.has_resolver("torchstereo_run_name"):
        OmegaConf.register_new_resolver("torchstereo_run_name", run_folder_name)


_register_resolvers()


#: Keys that the code reads although no config file sets them, so that ``+key=value`` adds
#: them: a grid in one pass (``+sweep.beta=[0,10]``, ``+sweep.amplitude=[...]``; the grid
#: refuses other sub-keys) and the random streams of the two classes (``+class_streams``).
ADDED_KEYS = ("sweep", "sweep.beta", "sweep.amplitude", "class_streams")


def config_keys(cfg: Any) -> list[str]:
    """Every dotted key of the composed configuration ``cfg`` (Hydra's own aside), and
    :data:`ADDED_KEYS`: the keys an override may name."""
    from omegaconf import OmegaConf

    container = OmegaConf.to_container(cfg, resolve=False)
    container.pop("hydra", None)
    keys: list[str] = []

    def walk(node: Any, prefix: str) -> None:
        for key, value in node.items():
            keys.append(f"{prefix}{key}")
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")

    walk(container, "")
    return [*keys, *(key for key in ADDED_KEYS if key not in keys)]


def nearest_key(key: str, keys: Sequence[str]) -> str | None:
    """The key of ``keys`` closest in spelling to ``key`` (``render.bta`` → ``render.beta``),
    or ``None`` when none is close."""
    import difflib

    key = key.lstrip("+~")
    close = difflib.get_close_matches(key, list(keys), n=1, cutoff=0.6)
    if not close:  # a misspelt leaf of a right group: compare the leaves of that group
        group, _, leaf = key.rpartition(".")
        leaves = {k.rpartition(".")[2]: k for k in keys if k.rpartition(".")[0] == group}
        close = [leaves[m] for m in difflib.get_close_matches(leaf, list(leaves), n=1)]
    return close[0] if close else None


def did_you_mean(key: str, keys: Sequence[str]) -> str:
    """``"; did you mean render.beta?"`` for a misspelt ``key``, or ``""``."""
    near = nearest_key(key, keys)
    return f"; did you mean {near}?" if near else ""


def check_added_keys(cfg: Any, overrides: Sequence[str]) -> None:
    """Refuse a ``+key=value`` override (a key no config file sets) that no part of torchstereo
    reads: it would be accepted and silently ignored (``+n_image=10`` runs the default
    ``n_images``). A key is read when it is one of :data:`ADDED_KEYS`, a config group's choice
    (``+channels=laguerre_gauss``), or a parameter of the ``_target_`` of its node
    (``+channels.n_depth_channels=2`` with ``channels=mscho_c``). One :class:`ConfigError`
    naming the nearest key."""
    from omegaconf import OmegaConf

    choices = OmegaConf.select(cfg, "hydra.runtime.choices", default=None) or {}
    for line in overrides:
        line = str(line)
        if not line.startswith("+"):
            continue
        key = line.partition("=")[0].lstrip("+")
        if key.split(".", 1)[0] in ("hydra", *ADDED_KEYS) or key in choices or _is_group(key):
            continue
        parent, _, leaf = key.rpartition(".")
        if parent and _target_reads(OmegaConf.select(cfg, parent, default=None), leaf):
            continue
        keys = [k for k in config_keys(cfg) if k != key]
        raise ConfigError(
            f"{line.partition('=')[0]}: no part of torchstereo reads {key}, so the value would "
            f"be ignored{did_you_mean(key, keys) or '; see docs/config.md for the keys'}"
        )


def _is_group(key: str) -> bool:
    """Whether ``key`` names a config group (``+channels=laguerre_gauss`` adds its option)."""
    return "." not in key and (conf_files() / key).is_dir()


def _target_reads(node: Any, name: str) -> bool:
    """Whether the ``_target_`` of the config ``node`` takes a parameter ``name``."""
    import inspect

    target = node.get("_target_") if hasattr(node, "get") else None
    if not target:
        return False
    from hydra.utils import get_object

    try:
        parameters = inspect.signature(get_object(str(target))).parameters
    except (ImportError, AttributeError, TypeError, ValueError):
        return False
    return name in parameters or any(p.kind is p.VAR_KEYWORD for p in parameters.values())


def compose(overrides: Sequence[str] = ()):
    """The run configuration for ``overrides`` (command-line syntax), for notebooks and tests.

    Example::

        from torchstereo import compose, run
        result = run(compose(["experiment=stereo_v_white", "n_images=2000"]),
                     output_dir="outputs/notebook")
        result["snr"], result["ci_low"], result["ci_high"]
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    conf_files()  # a readable error when the configs are not installed
    with initialize_config_module(config_module=CONF_PACKAGE, version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=list(overrides))
    check_added_keys(cfg, overrides)  # a +key nothing reads: refused, as on the command line
    return cfg


def conf_files():
    """The installed config folder, an :mod:`importlib.resources` ``Traversable``.

    ``conf_files() / "experiment"`` lists the experiments, in a wheel install as in a checkout
    (``pip install -e .``). Use ``importlib.resources.as_file`` for a path on disk.
    """
    from importlib.resources import files

    try:
        return files(CONF_PACKAGE)
    except ModuleNotFoundError:
        raise ConfigError(
            f"the configuration package {CONF_PACKAGE} is not installed; reinstall torchstereo "
            "(`pip install .` or `pip install -e .` from a checkout)"
        ) from None


def load_stage(group: str, name: str):
    """One option of a config group as its own file gives it (``conf/<group>/<name>.yaml``),
    read with OmegaConf and not composed: no defaults list, no overrides, no Hydra. For the
    front doors that build their stages without a run configuration (``observe()``), so that
    a stage's defaults have one home, its YAML file. An option whose file interpolates other
    keys of a run (``${images.layout}``) cannot be read alone and is refused. Each call returns
    a fresh node (the file is parsed once per process)."""
    import pickle

    return pickle.loads(_stage_bytes(group, name))


@functools.lru_cache(maxsize=64)
def _stage_bytes(group: str, name: str) -> bytes:
    import pickle

    from omegaconf import OmegaConf

    source = conf_files() / group / f"{name}.yaml"
    if not source.is_file():
        raise ConfigError(f"there is no {group} option {name!r} (conf/{group}/{name}.yaml)")
    node = OmegaConf.create(source.read_text(encoding="utf-8"))
    if "${" in OmegaConf.to_yaml(node):
        raise ConfigError(
            f"conf/{group}/{name}.yaml reads other keys of a run configuration; compose it"
        )
    return pickle.dumps(node)


def check_stereo_angle(beta: Any, key: str = "render.beta") -> None:
    """``beta`` is an observer's stereo angle in degrees, |β| ≤ :data:`~torchstereo.limits
    .MAX_BETA` (checked before torch is loaded, and again when the renderer is built)."""
    from torchstereo.limits import MAX_BETA

    try:
        angle = float(beta)
    except (TypeError, ValueError):
        angle = math.nan
    if isinstance(beta, bool) or not (math.isfinite(angle) and abs(angle) <= MAX_BETA):
        raise ConfigError(
            f"{key} must be a stereo angle in degrees in [-{MAX_BETA:g}, {MAX_BETA:g}] "
            f"(beyond it the views no longer form a stereo pair), got {beta!r}"
        )


def make_renderer(
    *,
    method: str = "mip",
    n_cameras: int = 2,
    beta: float = 0.0,
    axis: tuple[float, float, float] | list[float] = (0.0, 1.0, 0.0),
    projection: str = "orthographic",
    pixel_ratio: float = 1.0,
    size: int | tuple[int, int, int] | list[int] = 32,
    alpha: float = 1.0,
    backend: str = "plan",
    interpolation: str | None = None,
    samples_per_voxel: int = 1,
    slice_index: int | None = None,
    distance: float | None = None,
    fov: float | None = None,
    plan_cache: str | bool | None = None,
):
    """Build the visualization operator S (Eq. 8) from flat keys.

    The rig parameters Ω (Table 1: Ω1 ``pixel_ratio``, Ω2 ``n_cameras``, Ω3 ``beta`` in degrees,
    Ω4 ``axis``) and the renderer (x: ``method``, w: ``projection``) live side by side so that a
    command line can say ``render.beta=10``.
    """
    from torchstereo.render import Renderer, Rig

    check_stereo_angle(beta)
    rig_kwargs: dict[str, Any] = dict(
        n_cameras=int(n_cameras),
        beta=float(beta),
        axis=tuple(float(a) for a in axis),
        projection=projection,
        pixel_ratio=float(pixel_ratio),
        size=_size(size),
    )
    if distance is not None:
        rig_kwargs["distance"] = float(distance)
    if fov is not None:
        rig_kwargs["fov"] = float(fov)
    rig = Rig(**rig_kwargs)
    return Renderer(
        rig=rig,
        method=method,
        alpha=float(alpha),
        backend=backend,
        interpolation=interpolation,
        samples_per_voxel=int(samples_per_voxel),
        slice_index=slice_index,
        plan_cache=plan_cache,
    )


@dataclass(frozen=True)
class SignalSpec:
    """The signal s of Eq. (1): where it is inserted and its shape, amplitude in data units.

    ``space == "volume"``: a 3D Gaussian added to the voxels before S (Stereo_V, Ideal3D).
    ``space == "image"``: a 2D Gaussian added to each rendered view (the paper's Ideal2D and
    Stereo_2D use the middle-slice 2D signal, section 3.1).
    """

    kind: str
    amplitude: float
    variance: float
    size: tuple[int, int, int]
    center: tuple[float, ...] | None = None
    added = True  # the chain adds s to the signal-present class
    known = True
    content_fingerprint = None  # the config keys describe it

    @property
    def space(self) -> str:
        return "volume" if self.kind == "gaussian3d" else "image"

    def volume(self, *, device=None) -> torch.Tensor:
        """The ``(D, H, W)`` signal volume (``space == "volume"`` only)."""
        from torchstereo.volumes import Gaussian3D

        return Gaussian3D(
            size=self.size, variance=self.variance, amplitude=self.amplitude, center=self.center
        ).volume(device=device)

    def image(self, shape: tuple[int, int], *, device=None) -> torch.Tensor:
        """The ``(H', W')`` signal image (``space == "image"`` only)."""
        from torchstereo.volumes import Gaussian2D

        return Gaussian2D(
            size=tuple(shape), variance=self.variance, amplitude=self.amplitude, center=self.center
        ).image(device=device)


def make_signal(
    *,
    kind: str = "gaussian3d",
    amplitude: float = 0.05,
    units: str = "display",
    variance: float = 3.0,
    center: list[float] | None = None,
    size: int | tuple[int, int, int] | list[int] = 32,
) -> SignalSpec:
    """The signal from config keys; ``amplitude`` is the paper's a′ when ``units == "display"``.

    Example: a′ = 0.05 on the display scale is 0.05·255/32 ≈ 0.398 data units
    (docs/design.md, Units).
    """
    if kind not in SIGNAL_KINDS:
        raise ConfigError(f"signal.kind must be one of {SIGNAL_KINDS}, got {kind!r}")
    if units not in SIGNAL_UNITS:
        raise ConfigError(f"signal.units must be one of {SIGNAL_UNITS}, got {units!r}")
    if not math.isfinite(float(amplitude)):
        raise ConfigError(f"signal.amplitude must be finite, got {amplitude!r}")
    if not (math.isfinite(float(variance)) and float(variance) > 0):
        raise ConfigError(f"signal.variance must be a positive number, got {variance!r}")
    from torchstereo.volumes.units import display_to_data

    data_amplitude = (
        float(display_to_data(float(amplitude))) if units == "display" else float(amplitude)
    )
    return SignalSpec(
        kind=kind,
        amplitude=data_amplitude,
        variance=float(variance),
        size=_size(size),
        center=None if center is None else tuple(float(c) for c in center),
    )


@dataclass(frozen=True)
class EstimatorSpec:
    """Which Hotelling SNR estimator to use (docs/design.md, Statistics 1–3).

    ``theoretical``: K and Δ known (Ideal2D_T; needs a linear S and T and an analytic background
    covariance). ``known_difference``: Δ known, K estimated from the signal-absent images, or pooled
    with adjusted means over both classes when ``pooled``. ``unknown_means``: Δ is the mean
    difference of the two classes (Stereo_V with MIP).

    ``pinv`` is the pseudo-inverse rule (``torchstereo.stats.PinvRule``; a mapping
    ``{atol, rtol}`` from the config): by default the structural rank (eigenvalues above
    λmax·p·eps); ``pinv.atol=1e-4`` is the paper's Matlab ``pinv(K, 1e-4)`` (absolute, data
    units²), ``pinv.rtol`` a cut relative to λmax. ``rtol``, if given, is the same as
    ``pinv.rtol`` (the older spelling), and always reads the relative tolerance in force.

    ``interval`` chooses the interval reported as ``ci_low``/``ci_high``: ``exact`` (the
    Gaussian theory), ``influence`` (the exact one rescaled for non-Gaussian images from the
    decision variables of the first ``interval_sample`` images of each class,
    ``torchstereo.stats.influence``) or ``auto``: exact where the images are Gaussian (white
    noise through a linear S and T, :attr:`torchstereo.observer.Observer.gaussian_data`),
    influence everywhere else. The exact interval is always stored beside it.
    """

    name: str = "unknown_means"
    pooled: bool = False
    level: float = 0.95
    pinv: Any = None
    rtol: float | None = None
    interval: str = "auto"
    interval_sample: int = 4000

    def __post_init__(self) -> None:
        from torchstereo.stats.estimators import ESTIMATOR_TYPES
        from torchstereo.stats.hotelling import as_pinv_rule

        if self.name not in ESTIMATOR_TYPES:
            raise ConfigError(
                f"estimator.name must be one of {tuple(ESTIMATOR_TYPES)}, got {self.name!r}"
            )
        if not 0.0 < float(self.level) < 1.0:
            raise ConfigError(f"estimator.level must lie in (0, 1), got {self.level!r}")
        if self.interval not in INTERVALS:
            raise ConfigError(
                f"estimator.interval must be one of {INTERVALS}, got {self.interval!r}"
            )
        sample = self.interval_sample
        usable = isinstance(sample, int) and (sample == 0 or sample >= 100)
        if isinstance(sample, bool) or not usable:
            raise ConfigError(
                f"estimator.interval_sample must be 0 (keep none) or an integer >= 100, got "
                f"{sample!r}"
            )
        pinv = self.pinv
        if pinv is not None and not hasattr(pinv, "threshold"):
            try:
                pinv = {key: pinv[key] for key in pinv}  # a mapping or a DictConfig
            except TypeError as error:
                raise ConfigError(f"estimator.pinv must be a mapping, got {pinv!r}") from error
        try:
            rule = as_pinv_rule(pinv, rtol=self.rtol)
        except ValueError as error:
            raise ConfigError(f"estimator.pinv: {error}") from error
        object.__setattr__(self, "pinv", rule)
        object.__setattr__(self, "rtol", rule.rtol)

    def build(self):
        """The estimator object (``torchstereo.stats.ESTIMATOR_TYPES``) these settings name."""
        from torchstereo.stats.estimators import ESTIMATOR_TYPES, KnownDifference

        kind = ESTIMATOR_TYPES[self.name]
        extra = {"pooled": self.pooled} if issubclass(kind, KnownDifference) else {}
        return kind(level=self.level, pinv=self.pinv, **extra)

    @property
    def classes(self) -> tuple[str, ...]:
        """The image classes this estimator needs sampled."""
        return self.build().classes


CHANNEL_KINDS = ("laguerre_gauss", "dense_dog", "gabor", "sparse_dog")


@dataclass(frozen=True)
class ChannelSpec:
    """Channels applied to every displayed view before the moments (a stereo CHO).

    ``laguerre_gauss``: 2D Laguerre–Gauss channels of width ``width`` pixels centred on the
    signal (torchstereo.channels.laguerre_gauss_2d); ``width: auto`` is LCD_CT's rule
    a = ⅔ × the signal's diameter, resolved by :meth:`for_signal` from the signal's size
    (torchstereo.channels.channel_width_for_signal). ``dense_dog``: the dense
    difference-of-Gaussians channels of Abbey & Barrett (2001) tuned to human contrast
    sensitivity (torchstereo.channels.dense_dog_2d), the anthropomorphic stereo observer of the
    paper's discussion together with a human stereo angle (6–10°) and internal noise.
    ``gabor``: LCD_CT's Gabor channels, ``n_bands`` octave bands below ``f_max`` cycles/pixel
    × ``n_orientations`` × ``phases`` (torchstereo.channels.gabor_2d); ``n_channels`` must be
    their product. ``sparse_dog``: LCD_CT's sparse DoG channels σ_j = σ₀α^(j−1)
    (torchstereo.channels.sparse_dog_2d; ``sigma0``, ``alpha``, ``q``, ``sampling``; null
    gives LCD_CT's sparse values; ``dense_dog`` reads ``sigma0``, ``alpha``, ``q`` too, in its
    own indexing σ_j = σ₀αʲ, and is always sampled analytically).
    ``internal_noise_std`` adds N(0, std²) to every channel output, reproducibly per image
    (the proportional model K_int = ε·diag(K_v) is std = sqrt(ε·diag(K_v)) from a pilot run).
    The estimators then see p = views × n_channels.
    """

    kind: str = "laguerre_gauss"
    n_channels: int = 10
    width: float | str = 8.0
    internal_noise_std: float = 0.0
    n_bands: int = 4
    n_orientations: int = 4
    phases: Any = (0.0,)
    f_max: float = 0.125
    sigma0: float | None = None
    alpha: float | None = None
    q: float | None = None
    sampling: str | None = None

    #: Per-view channels read any views; only the volumetric CHOs need the slices.
    reads_slices = False
    #: Single stage: nothing to fit before the run.
    needs_training = False

    def __post_init__(self) -> None:
        if self.kind not in CHANNEL_KINDS:
            raise ConfigError(f"channels.kind must be one of {CHANNEL_KINDS}, got {self.kind!r}")
        _check_channel_set(
            self.n_channels,
            self.width,
            self.internal_noise_std,
            auto_width=self.kind == "laguerre_gauss",
        )
        phases = self.phases
        if isinstance(phases, int | float) and not isinstance(phases, bool):
            phases = (phases,)
        try:
            phases = tuple(float(p) for p in phases)
        except (TypeError, ValueError) as error:
            raise ConfigError(
                f"channels.phases must be a list of radians, got {phases!r}"
            ) from error
        if not phases or not all(math.isfinite(p) for p in phases):
            raise ConfigError(
                f"channels.phases must be a non-empty list of finite radians, got {phases!r}"
            )
        object.__setattr__(self, "phases", phases)
        for name in ("n_bands", "n_orientations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"channels.{name} must be an integer >= 1, got {value!r}")
        if not (math.isfinite(float(self.f_max)) and 0 < float(self.f_max) <= 0.5):
            raise ConfigError(
                f"channels.f_max must be in (0, 0.5] cycles/pixel, got {self.f_max!r}"
            )
        for name, low in (("sigma0", 0.0), ("alpha", 1.0), ("q", 1.0)):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(float(value)) and float(value) > low):
                raise ConfigError(
                    f"channels.{name} must be null or a number > {low:g}, got {value!r}"
                )
        if self.sampling not in (None, "dft", "analytic"):
            raise ConfigError(
                f"channels.sampling must be null, dft or analytic, got {self.sampling!r}"
            )
        if self.kind == "dense_dog" and self.sampling not in (None, "analytic"):
            raise ConfigError("channels.sampling: dense_dog channels are sampled analytically")
        if self.kind == "gabor":
            count = self.n_bands * self.n_orientations * len(phases)
            if int(self.n_channels) != count:
                raise ConfigError(
                    f"channels.n_channels must be n_bands × n_orientations × len(phases) = "
                    f"{self.n_bands} × {self.n_orientations} × {len(phases)} = {count} for "
                    f"kind=gabor, got {self.n_channels!r}"
                )

    def for_signal(
        self, *, variance: float | None = None, diameter: float | None = None
    ) -> ChannelSpec:
        """This spec with ``width: auto`` resolved from the signal's size (LCD_CT's rule).

        Give the signal's ``variance`` (pixels², a Gaussian signal: diameter 4√v) or its
        ``diameter`` (pixels, e.g. ``torchstereo.channels.insert_diameter`` of a truth mask);
        the width becomes ⅔ × diameter. A spec with a numeric width is returned unchanged.
        """
        from dataclasses import replace

        from torchstereo.channels import channel_width_for_signal

        if self.width != "auto":
            return self
        try:
            width = channel_width_for_signal(diameter=diameter, variance=variance)
        except ValueError as error:
            raise ConfigError(f"channels.width=auto: {error}") from error
        return replace(self, width=width)

    def build(self, views: int, shape: tuple[int, int]):
        """The :class:`torchstereo.channels.Channelizer` for ``views`` views of ``shape``."""
        from torchstereo.channels import (
            SPARSE_DOG,
            Channelizer,
            dense_dog_2d,
            gabor_2d,
            laguerre_gauss_2d,
            sparse_dog_2d,
        )

        n = int(self.n_channels)
        dog = {
            k: float(getattr(self, k))
            for k in ("sigma0", "alpha", "q")
            if getattr(self, k) is not None
        }
        if self.kind == "laguerre_gauss":
            if self.width == "auto":
                raise ConfigError(
                    "channels.width=auto is set from the signal's size: resolve it with "
                    "ChannelSpec.for_signal(variance=…) or (diameter=…) before build"
                )
            channels = laguerre_gauss_2d(n, float(self.width), shape)
        elif self.kind == "dense_dog":
            channels = dense_dog_2d(shape, n_channels=n, **dog)
        elif self.kind == "gabor":
            channels = gabor_2d(
                shape,
                n_bands=int(self.n_bands),
                n_orientations=int(self.n_orientations),
                phases=self.phases,
                f_max=float(self.f_max),
            )
        else:
            sparse = {k: v for k, v in SPARSE_DOG.items() if k != "n_channels"} | dog
            channels = sparse_dog_2d(shape, n_channels=n, sampling=self.sampling or "dft", **sparse)
        return Channelizer(channels=channels)  # float64: the channels as their formula gives them

    def internal_noise(self, outputs: int):
        """The internal-noise stage for ``outputs`` channel outputs, or ``None`` without it."""
        return _internal_noise(outputs, self.internal_noise_std)


def _check_channel_set(
    n_channels: Any, width: Any, internal_noise_std: Any, *, auto_width: bool = False
) -> None:
    """The checks every channel config shares: count, LG width (``auto`` where
    ``auto_width``), internal noise."""
    if isinstance(n_channels, bool) or int(n_channels) < 1:
        raise ConfigError(f"channels.n_channels must be >= 1, got {n_channels!r}")
    if isinstance(width, str):
        if not (auto_width and width == "auto"):
            allowed = "a positive number or auto" if auto_width else "a positive number"
            raise ConfigError(f"channels.width must be {allowed}, got {width!r}")
    elif not (math.isfinite(float(width)) and float(width) > 0):
        raise ConfigError(f"channels.width must be a positive number, got {width!r}")
    std = float(internal_noise_std)
    if not (math.isfinite(std) and std >= 0):
        raise ConfigError(f"channels.internal_noise_std must be >= 0, got {std!r}")


def _internal_noise(outputs: int, std: float):
    """N(0, std²) on each of ``outputs`` channel outputs, reproducible per image; or ``None``."""
    import torch

    from torchstereo.channels import InternalNoise

    if float(std) == 0.0:
        return None
    return InternalNoise(std=torch.full((int(outputs),), float(std)), key=1)


def _platisa_designs() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``PLATISA_DESIGNS`` and ``PLATISA_TWO_STAGE_DESIGNS`` (the channels module loads torch)."""
    from torchstereo.channels.platisa import DESIGNS, TWO_STAGE_DESIGNS

    return DESIGNS, TWO_STAGE_DESIGNS


def __getattr__(name: str) -> Any:
    #: ``PLATISA_DESIGNS``: the Platiša CHO designs (``torchstereo.channels.PlatisaCHO``;
    #: ``channels.design``), and ``PLATISA_TWO_STAGE_DESIGNS``: those with a template-training
    #: pass first. The config options of ``conf/channels`` name them ``sscho``, ``mscho_a``,
    #: ``mscho_b``, ``mscho_c``, ``vcho`` (each file sets its design). Read from the channels
    #: module on first use, so that composing a configuration does not load torch.
    if name == "PLATISA_DESIGNS":
        return _platisa_designs()[0]
    if name == "PLATISA_TWO_STAGE_DESIGNS":
        return _platisa_designs()[1]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: Class streams of the training images of the two-stage designs (the run's are 0 and 1).
TRAINING_STREAMS = (2, 3)


@dataclass(frozen=True)
class PlatisaSpec:
    """One of the volumetric CHOs of Platiša et al. (torchstereo.channels.PlatisaCHO).

    The views are the slices of the volume (``render=volume``; a central slab and patch with
    ``roi=[slices, rows, cols]``). ``design``: ``ss`` (central slice, p = n), ``msa`` / ``msb``
    (per-slice 2D CHO scores, then a Hotelling observer on the D scores, p = D), ``msc`` (the
    concatenated per-slice channel outputs, p = n·D), ``v`` (3D LG channels, p = n).

    The two-stage designs ``msa`` / ``msb`` need their slice templates. Given as
    ``templates`` (``[slices, n_channels]``) they are used as they are; otherwise the run fits
    them before the main pass (:mod:`torchstereo.engine.training`): on ``n_train`` images per
    class drawn from their own class streams (:data:`TRAINING_STREAMS`, independent of the
    images that measure the SNR), or on the analytic moments with ``estimator=theoretical``.
    The fit is a deterministic function of the configuration, so the configuration still
    describes the run; the fitted templates are stored in its results (``slice_templates``).
    """

    design: str = "v"
    n_channels: int = 10
    width: float = 8.0
    n_depth_channels: int | None = None
    n_train: int = 2000
    templates: Any = None
    internal_noise_std: float = 0.0

    def __post_init__(self) -> None:
        designs = _platisa_designs()[0]
        if self.design not in designs:
            raise ConfigError(f"channels.design must be one of {designs}, got {self.design!r}")
        _check_channel_set(self.n_channels, self.width, self.internal_noise_std)
        depth = self.n_depth_channels
        if depth is not None and (isinstance(depth, bool) or int(depth) < 1):
            raise ConfigError(f"channels.n_depth_channels must be null or >= 1, got {depth!r}")
        if depth is not None and self.design != "msc":
            raise ConfigError("channels.n_depth_channels applies to design=msc only")
        if isinstance(self.n_train, bool) or int(self.n_train) < 2:
            raise ConfigError(f"channels.n_train must be an integer >= 2, got {self.n_train!r}")

    #: The views must be the volume's slices (``render=volume``).
    reads_slices = True

    @property
    def needs_training(self) -> bool:
        """True for the two-stage designs, whose slice templates are fitted first."""
        return self.design in _platisa_designs()[1]

    def first_stage(self, views: int, shape: tuple[int, int]):
        """The first-stage channelizer of a two-stage design: the same 2D LG channels on
        every slice, without internal noise (its moments train the slice templates)."""
        return ChannelSpec(
            kind="laguerre_gauss", n_channels=int(self.n_channels), width=float(self.width)
        ).build(views, shape)

    def observer(self, views: int, shape: tuple[int, int]):
        """The :class:`torchstereo.channels.PlatisaCHO` for volumes of ``views`` slices."""
        from torchstereo.channels import PlatisaCHO

        depth = None if self.n_depth_channels is None else int(self.n_depth_channels)
        return PlatisaCHO(
            design=self.design,
            n_channels=int(self.n_channels),
            width=float(self.width),
            shape=(views, *shape),
            n_depth_channels=depth,
        )

    def build(self, views: int, shape: tuple[int, int]):
        """The channelizer applied to the rendered volumes (the final stage)."""
        cho = self.observer(views, shape)
        if not cho.needs_training:
            return cho.stage1
        if self.templates is None:
            raise ConfigError(
                f"channels.design={self.design} needs fitted slice templates; the run fits them "
                "on channels.n_train training images per class before the main pass"
            )
        import torch

        try:
            return cho.final_stage(torch.tensor(self.templates, dtype=torch.float64))
        except ValueError as error:
            raise ConfigError(f"channels.templates: {error}") from error

    def internal_noise(self, outputs: int):
        """Internal noise on the ``outputs`` final-stage outputs, or ``None`` without it."""
        return _internal_noise(outputs, self.internal_noise_std)


def _size(size: Any) -> tuple[int, int, int]:
    """The volume shape ``(D, H, W)`` of ``size`` (an int or ``[D, H, W]``), by the one parser
    of sizes (``torchstereo.volumes._checks.as_size``); a bad size is a ConfigError."""
    from torchstereo._validate import as_size

    try:
        return as_size(size)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def instantiate_node(node: Any) -> Any:
    """``hydra.utils.instantiate`` with a constructor's ``ValueError`` surfaced as ConfigError.

    A flat node (a ``_target_`` and plain values, the form of every stage config) is resolved
    and its target called directly, which is what ``instantiate(node, _convert_="all")`` does
    for it, at a tenth of the cost and without importing Hydra; anything else goes through
    Hydra."""
    try:
        flat = _flat_call(node)
        if flat is not None:
            target, kwargs = flat
            return target(**kwargs)
        from hydra.utils import instantiate

        return instantiate(node, _convert_="all")
    except ConfigError:
        raise
    except Exception as error:  # instantiate wraps constructor errors; surface the cause
        cause = error
        while cause.__cause__ is not None:
            cause = cause.__cause__
        raise ConfigError(f"invalid configuration: {cause}") from error


def _flat_call(node: Any) -> tuple[Any, dict] | None:
    """``(callable, keyword arguments)`` of a node with a ``_target_`` and no nested
    ``_target_`` or other special key, or ``None`` (then Hydra instantiates it)."""
    from omegaconf import OmegaConf

    if not OmegaConf.is_dict(node) or "_target_" not in node:
        return None
    values = OmegaConf.to_container(node, resolve=True)

    def nested(value: Any) -> bool:
        if isinstance(value, dict):
            return any(str(k).startswith("_") for k in value) or any(map(nested, value.values()))
        return isinstance(value, list) and any(map(nested, value))

    target = str(values.pop("_target_"))
    if any(str(key).startswith("_") for key in values) or any(map(nested, values.values())):
        return None
    module, _, attribute = target.rpartition(".")
    try:
        found = getattr(importlib.import_module(module), attribute) if module else None
    except (ImportError, AttributeError):
        found = None
    if not callable(found):
        return None  # Hydra resolves it, or says why it cannot
    return found, values
