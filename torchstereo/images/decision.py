"""Decision variables of the test images and the empirical ROC.

See docs/design.md, Observers on given images.

The Hotelling template estimated on the training images, ``w = K⁺Δ`` (Eq. 4; over the kept
eigenvalues of the pseudo-inverse rule), applied to each test image's data vector v gives the
decision variable ``t = wᵀv``. The test images are streamed in batches on the observer's device
and only the scalars ``t`` come back. From the two samples of t come the empirical AUC (the
Mann–Whitney statistic) with its interval, the decision-variable SNR and the ROC curve
(:mod:`torchstereo.stats.roc`); the estimate of the moments gives Φ(SNR/√2) beside them.

Names in ``/decision`` (docs/design.md, Results file): ``auc`` is the empirical AUC of the test
images, ``ci_low``/``ci_high`` its interval, ``snr_test`` the decision-variable SNR of the test
images and ``auc_from_snr_test`` = Φ(snr_test/√2); the training estimate keeps ``snr`` and
``auc_from_snr`` in ``/snr``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from torchstereo.volumes.base import CLASSES

__all__ = ["decision_attrs", "decision_group", "decision_variables", "test_observer"]


def test_observer(observer):
    """The observer's chain on the test part of the given images, sharing every stage."""
    return observer.on_part("test")


@torch.no_grad()
def decision_variables(observer, template: torch.Tensor, *, seed: int, batch_size: int):
    """``{"absent": t₀, "present": t₁}``: float64 NumPy decision variables ``wᵀv`` of every test
    image of each class, in the order of the test part."""
    tested = test_observer(observer)
    weights = template.to(tested.device, torch.float64)
    out = {}
    for cls in CLASSES:
        n = observer.background.part("test", cls).size
        parts = []
        for start in range(0, n, batch_size):
            vectors = tested(range(start, min(start + batch_size, n)), seed=seed, cls=cls)
            parts.append(vectors.to(torch.float64) @ weights)
        out[cls] = torch.cat(parts).cpu().numpy()  # one copy to the host per class
    return out


def decision_group(point, decided: dict) -> dict:
    """The ``/decision`` group of ``results.h5`` (and ``roc.csv`` in the point's folder) from
    the test decisions (:meth:`torchstereo.experiment.Experiment.decide`): the attributes of
    :class:`~torchstereo.stats.roc.AUCResult` (``auc``, ``ci_low``, ``ci_high``, ``se``,
    ``interval``, ``level``, ``n_absent``, ``n_present``, ``snr_test``,
    ``auc_from_snr_test``), the split, and the test decision variables with their positions."""
    from torchstereo.io.roc import write_roc_csv

    background = point.observer.background
    t_absent, t_present = decided["t_absent"], decided["t_present"]
    Path(point.out).mkdir(parents=True, exist_ok=True)
    write_roc_csv(Path(point.out) / "roc.csv", t_absent, t_present)
    attrs = decision_attrs(decided["summary"], background)
    group = {f"@{key}": value for key, value in attrs.items()}
    group["t_absent"] = t_absent
    group["t_present"] = t_present
    for cls in CLASSES:
        group[f"positions_{cls}"] = np.asarray(background.part("test", cls).positions)
    return group


def decision_attrs(summary, background) -> dict:
    """The attributes of ``/decision``: the summary of the decision variables
    (:class:`~torchstereo.stats.roc.AUCResult`) and the split that made the test images."""
    attrs = dict(summary.attrs())
    attrs["split"] = background.split
    attrs["test_fraction"] = background.test_fraction
    return attrs
