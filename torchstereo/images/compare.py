"""``compare(modalities)``: one observer on two or more modalities of the same cases, paired.

See docs/design.md, Paired comparisons and repeated splits.

A reader study compares modalities (two reconstructions, two displays, two doses) that image the
same cases. Each modality's stacks hold the same cases in the same order, so one seeded split
chooses the same training and test cases in every modality, and the differences are paired:

- ΔAUC of the test decision variables, with DeLong's correlated-ROC variance from the structural
  components (:func:`torchstereo.stats.delong_pairs`), a Wald interval and a p-value;
- ΔSNR of the training estimates, with the correlation of the two estimates from the influence
  of each sampled image (:func:`torchstereo.stats.influence_correlation`) and their valid
  intervals (:func:`torchstereo.stats.paired_snr_difference`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchstereo.images.observe import ObserveResult, _case_ids, _frame, _row, observe

__all__ = ["CompareResult", "compare"]


@dataclass
class CompareResult:
    """What :func:`compare` measured.

    ``results[name]``: each modality's :class:`~torchstereo.images.observe.ObserveResult`, all
    on the same split; ``auc_difference[(a, b)]``: ``delta`` = AUC_a − AUC_b of the test images,
    ``ci_low``, ``ci_high``, ``se``, ``p_value`` (and the DeLong details); ``snr_difference[(a,
    b)]``: ``delta`` = SNR_a − SNR_b of the training estimates with ``ci_low``, ``ci_high``,
    ``se``, ``p_value`` and the ``correlation`` of the two estimates. Pairs in the order of the
    modalities, ``a`` before ``b``.
    """

    results: dict[str, ObserveResult]
    auc_difference: dict[tuple[str, str], dict[str, Any]]
    snr_difference: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)

    def to_imrmc(self, path: str | os.PathLike, *, reader: str = "torchstereo") -> Path:
        """The test decision variables of every modality as an iMRMC input file (one reader,
        the model observer; the cases named by their positions in the given stacks)."""
        from torchstereo.io.imrmc import write_imrmc

        first = next(iter(self.results.values()))
        scores = {name: (r.t_absent, r.t_present) for name, r in self.results.items()}
        return write_imrmc(
            path, scores, reader=reader, case_ids=_case_ids(first),
            description="torchstereo model observer: test decision variables per modality",
        )  # fmt: skip

    def forest_plot(self, target, *, title: str | None = None):
        """The ΔAUC of every pair as a forest plot (:func:`torchstereo.figures.forest_plot`):
        ``target`` an Axes, or a path where the PNG is written."""
        from torchstereo.figures import forest_plot

        level = next(iter(self.auc_difference.values()))["level"]
        return forest_plot(target, self.auc_difference, level=level, title=title)

    def to_frame(self):
        """A pandas DataFrame, one row per modality (pandas is an optional dependency:
        ``pip install 'torchstereo[tables]'``)."""
        rows = [{"modality": name, **_row(r)} for name, r in self.results.items()]
        return _frame(rows)


def compare(modalities: dict, **observe_kwargs) -> CompareResult:
    """The same observer on each modality, on the same split, with paired differences.

    Args:
        modalities: ``{name: (absent, present)}`` (or ``(absent, present, absent_test,
            present_test)`` for given test sets), at least two, whose stacks hold the same
            cases in the same order (the same count per class in every modality).
        observe_kwargs: the arguments of :func:`~torchstereo.images.observe.observe` (channels,
            split, test_fraction, seed, level, …), the same for every modality. ``n_splits`` and
            ``output_dir`` are not taken: one split, in memory.

    Returns:
        :class:`CompareResult`.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> cases = rng.normal(size=(2, 300, 6, 6))  # what both modalities see of each case
        >>> def modality(contrast):  # the same cases, seen with their own noise
        ...     noise = rng.normal(size=(2, 300, 6, 6))
        ...     return cases[0] + noise[0], cases[1] + contrast + noise[1]
        >>> a, b = modality(0.4), modality(0.2)
        >>> c = compare({"fbp": a, "ir": b})
        >>> d = c.auc_difference[("fbp", "ir")]
        >>> d["ci_low"] < d["delta"] < d["ci_high"]
        True
    """
    from torchstereo.config import ConfigError
    from torchstereo.stats import (
        delong_pairs,
        influence_correlation,
        paired_snr_difference,
    )

    if not isinstance(modalities, dict) or len(modalities) < 2:
        raise ConfigError(
            "modalities must be a dict of at least two {name: (absent, present)}; got "
            f"{type(modalities).__name__} {modalities!r:.60}"
        )
    for refused in ("n_splits", "output_dir", "test"):
        if refused in observe_kwargs:
            why = (
                "give each modality's test images as (absent, present, absent_test, "
                "present_test)" if refused == "test" else "it runs one split of every "
                "modality in memory"
            )  # fmt: skip
            raise ConfigError(f"compare() takes no {refused}=: {why}")
    level = float(observe_kwargs.get("level", 0.95))
    results = {}
    for name, stacks in modalities.items():
        if not isinstance(stacks, tuple | list) or len(stacks) not in (2, 4):
            raise ConfigError(
                f"modalities[{name!r}] must be (absent, present) or (absent, present, "
                f"absent_test, present_test); got {type(stacks).__name__}"
            )
        test = tuple(stacks[2:]) if len(stacks) == 4 else None
        results[str(name)] = observe(
            stacks[0], stacks[1], test=test, _paired=True, **observe_kwargs
        )
    _check_same_cases(results)
    decisions = {name: (r.t_absent, r.t_present) for name, r in results.items()}
    auc = delong_pairs(decisions, level=level)
    snr = {}
    for a, b in auc:
        ra, rb = results[a], results[b]
        counts = (ra.snr["n_absent"], ra.snr["n_present"])
        if ra.influence is None or rb.influence is None:
            rho = float("nan")
        else:
            rho = influence_correlation(ra.influence, rb.influence, counts)
        snr[(a, b)] = paired_snr_difference(ra.snr, rb.snr, rho, level=level)
    return CompareResult(results=results, auc_difference=auc, snr_difference=snr)


def _check_same_cases(results: dict[str, ObserveResult]) -> None:
    """Every modality split the same cases: the same positions in training and test."""
    from torchstereo.config import ConfigError

    names = list(results)
    first = results[names[0]].split
    for name in names[1:]:
        other = results[name].split
        for part, positions in first.items():
            if not np.array_equal(positions, other[part]):
                raise ConfigError(
                    f"modalities {names[0]!r} and {name!r} do not hold the same cases: their "
                    f"{part.replace('_', ' ')} images differ ({len(positions)} against "
                    f"{len(other[part])}); a paired comparison needs the same cases, in the "
                    "same order, in every modality"
                )
