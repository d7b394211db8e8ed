"""``python -m torchstereo.docs``: the configuration reference, generated from the configs.

Every file of ``conf/`` opens with a comment that says what it is, and most keys carry an
inline comment that says what they mean. :data:`KEYS` adds, for every key, what a comment
does not hold: its unit and allowed range (those the constructors and
``torchstereo.engine.checks`` enforce), and its meaning where the file has no comment. From
these and the files' defaults this module writes ``docs/config.md`` and the lists of the
command line's ``--help`` (``conf/hydra/help/torchstereo.yaml``, through the ``torchstereo_help``
resolver).

``python -m torchstereo.docs`` rewrites docs/config.md; ``--check`` exits 1 when it is out of
date. A key added to a config without an entry in :data:`KEYS` fails the tests.
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchstereo.settings import setting_docs

#: ``key: (meaning or None for the file's own comment, unit, allowed values)``. A key is
#: ``group.key`` (``render.beta``), or a top-level key of config.yaml (``n_images``).
KEYS: dict[str, tuple[str | None, str, str]] = {
    # config.yaml (the run's own settings are declared in torchstereo.settings, added below)
    "size": (None, "voxels", "integer ≥ 1, or [D, H, W] of integers ≥ 1"),
    "roi": (None, "pixels or voxels", "null, or integers ≥ 1 within the views"),
    "roi_center": (None, "pixels", "null, or [row, col] that keeps the roi inside the views"),
    "output_dir": (None, "path", "null (derived from the configuration) or a folder"),
    "sweep": (None, "degrees; display scale", "null, or lists under the keys beta, amplitude"),
    # background
    "background._target_": ("the volume class Hydra instantiates", "", "a class name"),
    "background.size": ("volume edge (the run's `size`)", "voxels", "as `size`"),
    "background.mean": ("mean of the noise", "data units", "finite number"),
    "background.std": ("standard deviation σ of the noise", "data units", "number > 0"),
    "background.rng": (
        "white noise: mt19937 (per-volume generators on the CPU, the published streams) or "
        "philox (counter-based Philox4x32-10 normals made on the device)",
        "—",
        "mt19937, philox",
    ),
    "background.n_lumps": (
        "mean number of lumps in the padded volume",
        "lumps",
        "number ≥ 0 (an integer when poisson is false)",
    ),
    "background.lump_variance": ("variance σ² of each Gaussian lump", "voxels²", "number > 0"),
    "background.lump_amplitude": (
        "amplitude of each lump (the paper: 0.03 on the display scale, 0.239 data units)",
        "data units",
        "finite number",
    ),
    "background.padding": (
        "margin around the cube where lump centres may fall (null: 12 × the lump variance)",
        "voxels",
        "null or number ≥ 0",
    ),
    "background.poisson": (
        "draw the lump count from a Poisson law (true) or fix it (false)",
        "",
        "true | false",
    ),
    "background.k_bar": ("mean number of clusters K̄", "clusters", "number ≥ 0"),
    "background.n_bar": ("mean number of blobs per cluster N̄", "blobs", "number ≥ 0"),
    "background.lx": ("blob length Lx", "voxels", "number > 0"),
    "background.ly": ("blob length Ly", "voxels", "number > 0"),
    "background.lz": ("blob length Lz", "voxels", "number > 0"),
    "background.alpha": ("blob profile α of exp(−α·|r|^β / L)", "", "number > 0"),
    "background.beta": ("blob profile exponent β", "", "number > 0"),
    "background.sigma": (
        "spread σ of the blobs around their cluster centre, per axis",
        "voxels",
        "number > 0",
    ),
    "background.amplitude": ("blob amplitude", "data units", "finite number"),
    "background.absent": (
        "the signal-absent images (images.absent of experiment=user_images)",
        "path",
        "a file (.npy, .npz, .h5, .nii, .tif), a folder or a glob of PNG/TIFF files",
    ),
    "background.present": (
        "the signal-present images (images.present), the shape of the absent ones",
        "path",
        "as background.absent",
    ),
    "background.layout": (
        "what a 4-D stack holds (images.layout)",
        "",
        "null (3-D stacks: images) | images | views | volumes",
    ),
    "background.split": (
        "which images train the template and which test it (images.split)",
        "",
        "null (given with test images, else holdout) | holdout | resubstitution | given",
    ),
    "background.test_absent": (
        "the signal-absent test images of a given split (images.test_absent)",
        "",
        "null, or a path like images.absent (with test_present)",
    ),
    "background.test_present": (
        "the signal-present test images of a given split (images.test_present)",
        "",
        "null, or a path like images.present (with test_absent)",
    ),
    "background.scan": (
        "check every image when the stage is built (false: the run does, after its size checks)",
        "",
        "true | false",
    ),
    "background.split_index": (
        "which seeded holdout split (repeated splits; images.split_index)",
        "",
        "integer ≥ 0",
    ),
    "background.test_fraction": (
        "fraction of each class held out for testing (images.test_fraction)",
        "",
        "number in (0, 1), leaving ≥ 1 test and ≥ 2 training images",
    ),
    "background.seed": ("the holdout permutation's seed (the run's `seed`)", "", "integer ≥ 0"),
    # experiment=user_images: the images.* keys (the background, render and signal read them)
    "images.absent": (
        None,
        "path",
        "a file (.npy, .npz, .h5, .nii, .tif), a folder or a glob of PNG/TIFF files (required)",
    ),
    "images.present": (None, "path", "as images.absent, the same shape (required)"),
    "images.layout": (None, "", "null (3-D stacks: images) | images | views | volumes"),
    "images.dataset": (None, "", "null (the only one) or a name in both files"),
    "images.test_absent": (None, "path", "null, or as images.absent (with test_present)"),
    "images.test_present": (None, "path", "null, or as images.present (with test_absent)"),
    "images.split": (None, "", "null | holdout | resubstitution | given"),
    "images.test_fraction": (
        None,
        "",
        "number in (0, 1), leaving ≥ 1 test and ≥ 2 training images",
    ),
    "images.split_index": (None, "", "integer ≥ 0"),
    "images.signal": (None, "data units", "null, or a .npy image (H, W) or item"),
    "images.auc_interval": (None, "", "delong | bootstrap"),
    "render.layout": (
        "volumes: the given views are slices (Platiša designs, 3-D roi)",
        "",
        "null | images | views | volumes",
    ),
    "signal.values": (
        "the known Δ of given images (images.signal)",
        "data units",
        "null (estimated from the class means), or a .npy image (H, W) or item",
    ),
    "background.path": (
        "the file of volumes (.npy, .npz, .h5, .nii)",
        "path",
        "an existing file (required)",
    ),
    "background.dataset": (
        "the array or HDF5 dataset to read (null: the only one)",
        "",
        "null or a name in the file",
    ),
    "background.streams": (
        "disjoint blocks the file is split into (one per class)",
        "blocks",
        "integer ≥ 1",
    ),
    "background.standardize": (
        "subtract the file's grand mean, divide by its standard deviation",
        "",
        "true | false",
    ),
    # signal
    "signal._target_": ("the factory Hydra calls", "", "torchstereo.config.make_signal"),
    "signal.kind": (
        "3D spot in the voxels (before S) or 2D spot in each view",
        "",
        "gaussian3d | gaussian2d",
    ),
    "signal.amplitude": (None, "display scale (0–1 of 8 bits) or data units", "finite number"),
    "signal.units": (
        "the scale of amplitude: display (a′ · 255 / 32 data units) or data",
        "",
        "display | data",
    ),
    "signal.variance": ("variance of the Gaussian spot", "voxels² (pixels² in 2D)", "number > 0"),
    "signal.center": (
        "centre of the spot (null: the centre of the volume or view)",
        "voxels (pixels in 2D)",
        "null or one coordinate per axis",
    ),
    "signal.size": ("volume edge (the run's `size`)", "voxels", "as `size`"),
    # render
    "render._target_": ("the factory Hydra calls", "", "torchstereo.config.make_renderer"),
    "render.method": (
        "the rendering x: maximum or minimum intensity projection, absorption, "
        "one slice, every slice",
        "",
        "mip | minip | absorption | slice | volume",
    ),
    "render.n_cameras": ("Ω2, number of cameras", "cameras", "integer ≥ 1 (1 needs beta = 0)"),
    "render.beta": (None, "degrees", "[-90, 90]"),
    "render.axis": (
        "Ω4, rotation axis of the cameras (x, y, z)",
        "",
        "3 finite numbers, not all 0 when beta ≠ 0",
    ),
    "render.projection": (None, "", "orthographic | perspective"),
    "render.pixel_ratio": (None, "pixels per voxel", "number > 0"),
    "render.size": ("volume edge (the run's `size`)", "voxels", "as `size`"),
    "render.alpha": ("absorption opacity per voxel (1: the first voxel hit)", "", "(0, 1]"),
    "render.backend": (
        "how rays are read: a precomputed ray plan or torch grid_sample",
        "",
        "plan | grid_sample",
    ),
    "render.interpolation": (
        "null: exact traversal (plan) or trilinear (grid_sample)",
        "",
        "null | exact (plan only) | nearest | trilinear",
    ),
    "render.samples_per_voxel": (
        "samples per voxel along a ray (sampled interpolation only)",
        "samples",
        "integer ≥ 1",
    ),
    "render.slice_index": (None, "slice", "null or integer in [0, D)"),
    "render.plan_cache": (
        "where ray plans slow to build (a large or oblique rig) are kept across runs (null: "
        "$TORCHSTEREO_PLAN_CACHE, else ~/.cache/torchstereo/plans). A cached plan equals the "
        "built one, so the key is not in the run fingerprint",
        "folder",
        "null | a folder | false",
    ),
    # display
    "display._target_": ("the display operator class Hydra instantiates", "", "a class name"),
    "display.left_to_right": (
        "leakage c of the left image into the right eye",
        "fraction",
        "[0, 1]",
    ),
    "display.right_to_left": (
        "leakage of the right image into the left eye (null: as left_to_right)",
        "fraction",
        "null or [0, 1]",
    ),
    "display.map_path": (
        "per-pixel crosstalk maps (.npy [H, W] or [2, H, W], .csv)",
        "path",
        "null or an existing file",
    ),
    "display.std": (
        "absolute floor of the display noise standard deviation",
        "data units",
        "number ≥ 0",
    ),
    "display.relative": ("noise standard deviation per unit of |L|", "", "number ≥ 0"),
    "display.bits": ("bit depth of the gray levels", "bits", "integer in [1, 16]"),
    "display.gray_offset": (
        "gray level of data value 0 (null: 128 at 8 bits)",
        "gray levels",
        "null or [0, 2^bits − 1]",
    ),
    "display.gray_scale": (
        "gray levels per data unit (null: 32 at 8 bits)",
        "gray levels",
        "null or number > 0",
    ),
    "display.rounding": ("how data become integer levels", "", "nearest | truncate"),
    "display.ops": (
        "display operators applied in order (each a `_target_` node)",
        "",
        "list of display operators",
    ),
    # channels
    "channels._target_": (
        "the channel specification Hydra instantiates",
        "",
        "ChannelSpec | PlatisaSpec",
    ),
    "channels.kind": ("the channel family", "", "laguerre_gauss | dense_dog | gabor | sparse_dog"),
    "channels.n_channels": (
        "channels per view (per slice for the Platiša designs)",
        "channels",
        "integer ≥ 1",
    ),
    "channels.width": (
        "Laguerre–Gauss width a (unused by the other kinds); auto: LCD_CT's rule a = 2/3 × the "
        "signal's diameter (a Gaussian of variance v: diameter 4√v), ChannelSpec.for_signal",
        "pixels",
        "number > 0, or auto (laguerre_gauss)",
    ),
    "channels.n_bands": (None, "octave bands", "integer ≥ 1 (gabor)"),
    "channels.n_orientations": (None, "orientations", "integer ≥ 1 (gabor)"),
    "channels.phases": (None, "radians", "non-empty list of numbers (gabor)"),
    "channels.f_max": (None, "cycles/pixel", "(0, 0.5] (gabor)"),
    "channels.sigma0": (
        "σ of the first channel's profiles (null: the kind's published value)",
        "cycles/pixel",
        "null or number > 0 (sparse_dog, dense_dog)",
    ),
    "channels.alpha": (None, "", "null or number > 1 (sparse_dog, dense_dog)"),
    "channels.q": (None, "", "null or number > 1 (sparse_dog, dense_dog)"),
    "channels.sampling": (None, "", "dft | analytic (sparse_dog)"),
    "channels.internal_noise_std": (
        "standard deviation of the internal noise added to every channel output",
        "channel output units",
        "number ≥ 0",
    ),
    "channels.design": ("the Platiša CHO design", "", "ss | msa | msb | msc | v"),
    "channels.n_train": (
        "training images per class for the slice templates",
        "images",
        "integer ≥ 2",
    ),
    "channels.templates": (None, "", "null or [slices, n_channels] numbers"),
    "channels.n_depth_channels": (None, "channels", "null or integer ≥ 1 (design msc only)"),
    # estimator
    "estimator._target_": ("the estimator specification", "", "torchstereo.config.EstimatorSpec"),
    "estimator.name": (
        "which Hotelling SNR estimator",
        "",
        "theoretical | known_difference | unknown_means",
    ),
    "estimator.pooled": (
        "known_difference: pool both classes with adjusted means",
        "",
        "true | false",
    ),
    "estimator.level": (None, "probability", "(0, 1)"),
    "estimator.interval": (
        "auto: exact for Gaussian data (white noise through a linear S and T), else "
        "influence: the exact interval rescaled by the influence-function SE ratio of the "
        "decision variable, valid for non-Gaussian images; exact: always the Gaussian theory",
        "",
        "auto | exact | influence",
    ),
    "estimator.interval_sample": (
        "images per class (the first ones) whose decision variables wᵀg give the skewness "
        "and kurtosis of the influence interval",
        "images",
        "0 (none: exact intervals only) or an integer >= 100 (at most n_images are used)",
    ),
    "estimator.pinv.atol": (
        "keep eigenvalues λ > atol (Matlab's pinv(K, atol); the paper: "
        "1e-4); null with rtol null: the structural rank",
        "data units²",
        "null or number ≥ 0",
    ),
    "estimator.pinv.rtol": ("keep eigenvalues λ > rtol·λmax", "", "null or number ≥ 0"),
    # fabric (Lightning Fabric's own arguments)
    "fabric._target_": (
        "what launches the ranks",
        "",
        "torchstereo.engine.single.make_fabric (one process: no Lightning import) | "
        "lightning_fabric.Fabric",
    ),
    "fabric.accelerator": ("device kind", "", "auto | cpu | gpu | cuda | mps"),
    "fabric.devices": (
        "devices (processes) per node; -1: every visible GPU",
        "devices",
        "integer ≥ 1 or -1",
    ),
    "fabric.strategy": ("how processes are launched", "", "auto | ddp | ddp_spawn"),
    "fabric.num_nodes": ("nodes", "nodes", "integer ≥ 1"),
    "fabric.precision": (
        "Fabric precision plug-in; the moments are float64 whatever it is",
        "",
        "32-true",
    ),
    # observer (set by the observer and experiment files)
    "observer.name": ("the observer's name in logs, results and folder names", "", "any string"),
}
KEYS.update(setting_docs())

#: The keys the command line's ``--help`` lists: those that README.md, docs/ and the experiment
#: files set most often besides the experiment and the groups (counted when this list was made:
#: n_images 6, render.beta 5, signal.amplitude 4, jackknife_blocks 4, background.path 4).
MOST_USED_KEYS = (
    "n_images",
    "render.beta",
    "signal.amplitude",
    "jackknife_blocks",
    "background.path",
)

#: The default shown for a key that every option of a global group sets itself.
PER_OPTION = "(each option's)"
_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w]*):(?P<rest>.*)$")


@dataclass(frozen=True)
class KeyDoc:
    """One documented key: its name, default, meaning, unit and allowed values."""

    key: str
    default: Any
    meaning: str
    unit: str
    allowed: str


def conf_root():
    """The installed configs (``conf/`` of a checkout)."""
    from torchstereo.config import conf_files

    return conf_files()


def leading_comment(text: str) -> str:
    """The comment block a config file opens with, without ``@package`` lines, as one line."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        body = line[1:].strip()
        if not body.startswith("@package"):
            lines.append(body)
    return " ".join(" ".join(lines).split())


def summary(text: str, width: int = 76) -> str:
    """The first sentence of ``text`` in at most ``width`` characters: if it is longer, the
    part before its first colon (when that says enough), else shortened at a word."""
    first = re.split(r"(?<=[.])\s+(?=[A-Z`])", text, maxsplit=1)[0].rstrip(".")
    head = first.split(": ", 1)[0]
    if len(first) > width and len(head) >= 25:
        first = head
    return textwrap.shorten(first, width=width, placeholder=" …")


def inline_comments(text: str) -> dict[str, str]:
    """``{dotted key: its inline comment}`` of a YAML file (block mappings; list items and
    their keys are not followed)."""
    comments: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    for line in text.splitlines():
        match = _KEY_LINE.match(line)
        if match is None:
            continue
        indent, key, rest = len(match["indent"]), match["key"], match["rest"]
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = ".".join([*(name for _, name in stack), key])
        value, _, comment = rest.partition("#")
        if comment.strip() and "'" not in value and '"' not in value:
            comments[path] = " ".join(comment.split())
        if not value.strip():
            stack.append((indent, key))
    return comments


def flatten(node: dict, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` of a nested mapping; lists and empty mappings are values."""
    for key, value in node.items():
        if isinstance(value, dict) and value:
            yield from flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _yaml(text: str) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.create(text), resolve=False) or {}


def _file_keys(text: str, group: str | None) -> Iterator[tuple[str, Any, str]]:
    """``(name, default, inline comment)`` of every key of one config file (``group``: None
    for config.yaml, whose ``defaults`` and ``hydra`` sections are Hydra's)."""
    content = _yaml(text)
    content.pop("defaults", None)
    if group is None:
        content.pop("hydra", None)
    comments = inline_comments(text)
    for key, default in flatten(content):
        yield (key if group is None else f"{group}.{key}"), default, comments.get(key, "")


def documented_keys(text: str, group: str | None) -> list[KeyDoc]:
    """Every key of one config file with its documentation."""
    docs = []
    for name, default, comment in _file_keys(text, group):
        meaning, unit, allowed = KEYS[name]
        docs.append(KeyDoc(name, default, meaning or comment, unit, allowed))
    return docs


def experiment_keys(option: str) -> list[KeyDoc]:
    """The keys of the nodes an experiment file defines for itself (``images.*`` of
    experiment=user_images): mappings that are neither a config group, ``observer`` nor a
    key of config.yaml (``sweep``).
    A key missing from :data:`KEYS` keeps its file comment as its meaning."""
    if option in (None, "None", "null"):
        return []
    path = conf_root() / "experiment" / f"{option}.yaml"
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    content = _yaml(text)
    groups = {group for group, _ in group_options()} | {"observer", "hydra", "defaults"}
    groups |= set(_yaml((conf_root() / "config.yaml").read_text(encoding="utf-8")))  # sweep
    own = {k for k, v in content.items() if isinstance(v, dict) and k not in groups}
    comments = inline_comments(text)
    docs = []
    for key, default in flatten({k: content[k] for k in sorted(own)}):
        meaning, unit, allowed = KEYS.get(key, (None, "", ""))
        docs.append(KeyDoc(key, default, meaning or comments.get(key, ""), unit, allowed))
    return docs


def undocumented_keys() -> list[str]:
    """Keys of the configs that :data:`KEYS` lacks, or that have no meaning anywhere."""
    root = conf_root()
    sources = [(None, (root / "config.yaml").read_text(encoding="utf-8"))]
    for group, option in group_options():
        if group not in ("experiment", "observer"):
            sources.append((group, (root / group / f"{option}.yaml").read_text(encoding="utf-8")))
    missing = {
        name
        for group, text in sources
        for name, _, comment in _file_keys(text, group)
        if name not in KEYS or not (KEYS[name][0] or comment)
    }
    for group, option in group_options():
        if group == "experiment":
            missing |= {doc.key for doc in experiment_keys(option) if not doc.meaning}
    return sorted(missing)


def group_options() -> list[tuple[str, str]]:
    """``(group, option)`` of every config file of a group (hydra/ aside), sorted."""
    root = conf_root()
    found = []
    for folder in root.iterdir():
        if folder.is_dir() and folder.name not in ("hydra", "__pycache__"):
            found += [
                (folder.name, f.name.removesuffix(".yaml"))
                for f in folder.iterdir()
                if f.name.endswith(".yaml")
            ]
    return sorted(found)


def defaults() -> dict[str, str | None]:
    """The option each group takes by default (config.yaml's defaults list)."""
    chosen: dict[str, str | None] = {}
    for entry in _yaml((conf_root() / "config.yaml").read_text(encoding="utf-8"))["defaults"]:
        if isinstance(entry, dict):
            for group, option in entry.items():
                if "/" not in group and not group.startswith("override"):
                    chosen[group] = option
    return chosen


def describe(group: str, option: str) -> str:
    return leading_comment((conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8"))


def settings(group: str, option: str) -> list[str]:
    """What a global file (an experiment, an observer) selects and sets, as overrides."""
    content = _yaml((conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8"))
    out = []
    for entry in content.pop("defaults", None) or []:
        if isinstance(entry, dict):
            for key, value in entry.items():
                out.append(f"{key.removeprefix('override ').lstrip('/')}={value}")
    sweep = content.get("hydra", {}).get("sweeper", {}).get("params", {})
    content.pop("hydra", None)
    out += [f"{key}={_value(value)}" for key, value in flatten(content)]
    out += [f"-m {key}={value}" for key, value in sweep.items()]
    return out


def _value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict) and "_target_" in value:  # a node: its class and settings
        settings = ", ".join(f"{k}={_value(v)}" for k, v in value.items() if k != "_target_")
        return f"{str(value['_target_']).rsplit('.', 1)[-1]}({settings})"
    return str(value)


# ---------------------------------------------------------------------------- the help text
def help_text(part: str, root: Any = None) -> str:
    """The generated parts of ``--help``: ``experiments``, ``groups`` or ``keys`` (with
    ``root``, the composed configuration, for the current choices and values)."""
    if part == "experiments":
        names = [option for group, option in group_options() if group == "experiment"]
        width = max(map(len, names))
        lines = [f"  {n:<{width}}  {summary(describe('experiment', n))}" for n in names]
    elif part == "groups":
        choices = root.hydra.runtime.choices if root is not None else defaults()
        options: dict[str, list[str]] = {}
        for group, option in group_options():
            if group != "experiment":
                options.setdefault(group, []).append(option)
        width = max(map(len, options))
        lines = []
        for group, names in options.items():
            chosen = str(choices.get(group))
            marked = [f"[{n}]" if n == chosen else n for n in names]
            if chosen not in names:
                marked.insert(0, f"[{_value(choices.get(group))}]")
            lines.append(f"  {group:<{width}}  {', '.join(marked)}")
    elif part == "keys":
        lines = []
        experiment = str(root.hydra.runtime.choices.get("experiment")) if root else None
        own = experiment_keys(experiment) if experiment else []
        for doc in own:  # the experiment's own keys first: they are what it reads
            value = _select(root, doc.key) if root is not None else doc.default
            value = "???" if value is None and doc.default == "???" else value  # required
            unit = f"{doc.unit}; " if doc.unit else ""
            lines += [f"  {doc.key}={_value(value)}  {doc.meaning}"]
            lines += [f"      {unit}allowed: {doc.allowed}"] if doc.allowed else []
        for key in MOST_USED_KEYS:
            if own and not _reads(root, key):
                continue  # a key of a stage this experiment does not use (render=given)
            doc, option = _key_doc(key)
            value = _select(root, key) if root is not None else doc.default
            setting = (
                f"{key}={_value(value)}"
                if value is not None or option is None
                else (f"{key}  (with {key.split('.')[0]}={option})")
            )
            unit = f"{doc.unit}; " if doc.unit else ""
            lines += [f"  {setting}  {doc.meaning}", f"      {unit}allowed: {doc.allowed}"]
    else:
        raise ValueError(f"part must be 'experiments', 'groups' or 'keys', got {part!r}")
    return "\n".join(lines).replace("$", "$$")  # Hydra fills the template with string.Template


def _reads(root: Any, key: str) -> bool:
    """Whether the composed configuration has ``key`` (a top-level key, or a key of a group
    whose chosen option defines it, or of a group with no option chosen yet)."""
    from omegaconf import OmegaConf

    group = key.split(".", 1)[0]
    if "." not in key or OmegaConf.select(root, group, default=None) is None:
        return True
    return OmegaConf.select(root, key, default="<absent>", throw_on_missing=False) != "<absent>"


def _select(root: Any, key: str) -> Any:
    from omegaconf import OmegaConf

    value = OmegaConf.select(root, key, default=None, throw_on_missing=False)
    return (
        None
        if value == "???"
        else OmegaConf.to_object(value)
        if OmegaConf.is_config(value)
        else value
    )


def _key_doc(key: str) -> tuple[KeyDoc, str | None]:
    """The documentation of ``key`` and the group option that defines it (``None`` for a
    top-level key); the group's default option first."""
    group = key.split(".", 1)[0]
    if "." not in key:
        text = (conf_root() / "config.yaml").read_text(encoding="utf-8")
        return next(d for d in documented_keys(text, None) if d.key == key), None
    options = [o for g, o in group_options() if g == group]
    default = defaults().get(group)
    for option in sorted(options, key=lambda o: o != default):
        text = (conf_root() / group / f"{option}.yaml").read_text(encoding="utf-8")
        for doc in documented_keys(text, group):
            if doc.key == key:
                return doc, option
    raise KeyError(f"no config file defines {key}")


def register_help_resolver() -> None:
    """``${torchstereo_help:experiments}``, ``…:groups`` and ``…:keys`` in the help template
    (``conf/hydra/help/torchstereo.yaml``)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("torchstereo_help"):
        OmegaConf.register_new_resolver(
            "torchstereo_help", lambda part, *, _root_: help_text(part, _root_)
        )


# ---------------------------------------------------------------------------- docs/config.md
def _cell(value: Any) -> str:
    text = value if isinstance(value, str) else _value(value)
    return text.replace("|", "\\|") or "–"


def _table(docs: list[KeyDoc]) -> list[str]:
    if not docs:
        return ["No keys of its own.", ""]
    rows = ["| key | default | meaning | unit | allowed |", "|---|---|---|---|---|"]
    for doc in docs:
        default = PER_OPTION if doc.default == PER_OPTION else f"`{_value(doc.default)}`"
        cells = (f"`{doc.key}`", default, doc.meaning, doc.unit, doc.allowed)
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return [*rows, ""]


def config_markdown() -> str:
    """The text of docs/config.md."""
    root = conf_root()
    out = [
        "# Configuration reference",
        "",
        "Generated by `python -m torchstereo.docs` from the files of `conf/` (each file's",
        "opening comment, its keys, their defaults and comments) and the units and allowed",
        "values in `torchstereo/docs.py`; do not edit by hand (a test fails when this page is",
        "out of date). Set a key on the command line (`python -m torchstereo render.beta=10`),",
        "choose a group's option with `group=option` (`background=lumpy`), or pass the same",
        "overrides to `torchstereo.compose([...])`. `python -m torchstereo --cfg job` prints",
        "the composed configuration.",
        "",
        "## Run settings (`config.yaml`)",
        "",
        *_table(documented_keys((root / "config.yaml").read_text(encoding="utf-8"), None)),
    ]
    chosen = defaults()
    by_group: dict[str, list[str]] = {}
    for group, option in group_options():
        by_group.setdefault(group, []).append(option)
    order = [g for g in chosen if g in by_group] + sorted(set(by_group) - set(chosen))
    for group in order:
        default = chosen.get(group)
        out += [f"## `{group}`", ""]
        out += [f"Choose with `{group}=NAME`; default: `{_value(default)}`.", ""]
        if group == "observer":  # global files: their own keys, set by every option
            own = [k for k in KEYS if k.startswith("observer.")]
            out += _table([KeyDoc(k, PER_OPTION, *KEYS[k]) for k in own])
        for option in by_group[group]:
            out += [f"### `{group}={option}`", "", describe(group, option), ""]
            if group in ("experiment", "observer"):
                own = experiment_keys(option) if group == "experiment" else []
                nodes = {doc.key.split(".", 1)[0] for doc in own}
                sets = [s for s in settings(group, option) if s.split("=")[0].split(".")[0]
                        not in nodes]  # fmt: skip
                out += ["Sets: " + ", ".join(f"`{s}`" for s in sets) + ".", ""]
                if own:
                    out += [f"Its own keys ({', '.join(f'`{n}.*`' for n in sorted(nodes))}):", ""]
                    out += _table(own)
                continue
            text = (root / group / f"{option}.yaml").read_text(encoding="utf-8")
            out += _table(documented_keys(text, group))
    return "\n".join(out).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchstereo.docs",
        description="Write the configuration reference docs/config.md from the configs.",
    )
    parser.add_argument("--output", type=Path, default=Path("docs/config.md"), help="the file")
    parser.add_argument("--check", action="store_true", help="exit 1 if the file is out of date")
    options = parser.parse_args(argv)
    missing = undocumented_keys()
    if missing:
        print(f"keys without units and ranges in torchstereo/docs.py: {missing}", file=sys.stderr)
        return 1
    text = config_markdown()
    if options.check:
        current = options.output.read_text(encoding="utf-8") if options.output.exists() else ""
        if current != text:
            print(
                f"{options.output} is out of date: run python -m torchstereo.docs", file=sys.stderr
            )
            return 1
        return 0
    options.output.write_text(text, encoding="utf-8")
    print(f"wrote {options.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
