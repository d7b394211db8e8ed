"""The runs a report reads: one results file each, with the labels the tables and the
figures share.

:func:`load_runs` reads every ``results.h5`` under some folders (only what the report uses,
each size checked first; torchstereo.io.results); :class:`Run` is one of them. The labels
(:func:`channels_label`, :data:`CHO_LABELS`) and the flattened configuration
(:func:`flat_config`) are here because both :mod:`torchstereo.report` (tables) and
:mod:`torchstereo.figures` (figures) use them, and neither imports the other's privates.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchstereo.config import PLATISA_TWO_STAGE_DESIGNS
from torchstereo.volumes import data_to_display

#: z of a two-sided 95% interval.
Z95 = 1.959963984540054


@dataclass
class Run:
    """One results file, flattened into the fields the report groups by."""

    path: Path
    observer: str
    background: str
    beta: float
    amplitude: float  # a′ on the display scale
    n_images: int
    method: str
    snr: dict[str, Any]
    timing: dict[str, float]
    config: Any
    data: dict[str, Any] = field(default_factory=dict)
    #: Given images: the test images' empirical AUC (``/decision`` attributes), else empty.
    decision: dict[str, Any] = field(default_factory=dict)

    @property
    def paper_setup(self) -> bool:
        """The paper's setting: T = identity, no channels, two orthographic cameras."""
        cfg = self.config
        return (
            str(cfg.display.get("_target_", "")).endswith(".Identity")
            and cfg.get("channels") is None
            and int(cfg.render.get("n_cameras", 1)) in (1, 2)
            and cfg.render.get("projection", "orthographic") == "orthographic"
        )

    @property
    def se(self) -> float:
        """Standard error read off the interval's width (normal approximation): the exact
        interval's, or the influence one's for non-Gaussian images (``ci_method``)."""
        return (self.snr["ci_high"] - self.snr["ci_low"]) / (2 * Z95)


#: The datasets the tables and figures use (a name ending in ``/``: the whole group); the
#: others (the covariance, the means, the template) are never read by the report.
REPORT_DATASETS = (
    "kprime",
    "samples/",
    "convergence/",
    "influence/",
    "blocks/",
    "jackknife/",
    "decision/t_absent",
    "decision/t_present",
)

#: The attributes every run of the report needs, per group (``""``: the file's root).
REPORT_REQUIRE = {
    "": ("config", "observer"),
    "snr": ("snr", "ci_low", "ci_high", "level", "estimator"),
}


def load_runs(roots: Path | list[Path]) -> list[Run]:
    """Every complete results file under ``roots`` (a folder or several; a file found twice is
    read once), sorted by observer, background, a′, β.

    The template-training runs of two-stage CHOs (``<run>/train``) are not results; skipped.
    A file that cannot be used is skipped with one line on stderr naming it and why.
    """
    from omegaconf import OmegaConf

    from torchstereo.io.results import ResultsError, read_results

    paths = {}
    for root in [roots] if isinstance(roots, Path) else roots:
        for path in sorted(Path(root).rglob("results.h5")):
            paths.setdefault(path.resolve(), path)
    runs = []
    for path in paths.values():
        try:
            stored = read_results(path, datasets=REPORT_DATASETS, require=REPORT_REQUIRE)
            cfg = OmegaConf.create(stored["attrs"]["config"])
            if not OmegaConf.is_dict(cfg):
                raise ValueError("its 'config' attribute is not a configuration")
        except ResultsError as error:
            print(f"skipping {path}: {error.reason}", file=sys.stderr)
            continue
        except (OSError, ValueError, KeyError) as error:
            print(f"skipping {path}: {str(error).splitlines()[0]}", file=sys.stderr)
            continue
        amplitude = float(cfg.signal.get("amplitude", math.nan))  # given images: none
        if cfg.signal.get("units", "display") == "data":
            amplitude = float(data_to_display(amplitude))
        runs.append(
            Run(
                path=path,
                observer=str(stored["attrs"]["observer"]),
                background=str(cfg.background._target_).rsplit(".", 1)[-1],
                beta=float(cfg.render.get("beta", 0.0)),
                amplitude=round(amplitude, 6),
                n_images=int(cfg.n_images),
                method=str(cfg.render.get("method", "given")),
                snr=stored["snr"],
                timing=stored["timing"],
                config=cfg,
                data={
                    k: v
                    for k, v in stored.items()
                    if k not in ("attrs", "snr", "timing", "decision")
                },
                decision=stored.get("decision", {}),
            )
        )
    runs.sort(key=lambda r: (r.observer, r.background, r.amplitude, r.beta, str(r.path)))
    return runs


def text(value: Any) -> str:
    return "" if value is None else str(value)


def channels_label(run: Run) -> str:
    """The channels of a channelized run ("" for none): a kind, or a Platiša design."""
    channels = run.config.get("channels")
    if channels is None:
        return ""
    design = cho_design(run)
    if design is None:
        return f"{channels.kind} × {channels.n_channels}"
    label = CHO_LABELS[design].replace("$_", "_").replace("$", "")
    if design in PLATISA_TWO_STAGE_DESIGNS:
        label += f" (n_train={int(channels.n_train)})"
    return label


def flat_config(config: Any) -> dict[str, Any]:
    from omegaconf import OmegaConf

    out: dict[str, Any] = {}

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}{key}.")
        elif not isinstance(node, list):
            out[prefix[:-1]] = node

    walk(OmegaConf.to_container(config, resolve=True), "")
    return out


#: Figure label of each Platiša design (mathtext; summary.csv drops the ``$``).
CHO_LABELS = {
    "ss": "ssCHO",
    "msa": "msCHO$_a$",
    "msb": "msCHO$_b$",
    "msc": "msCHO$_c$",
    "v": "vCHO",
}


def cho_design(run: Run) -> str | None:
    channels = run.config.get("channels")
    if channels is None or not str(channels.get("_target_", "")).endswith(".PlatisaSpec"):
        return None
    return str(channels.design)
