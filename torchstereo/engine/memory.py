"""One estimate of the memory a run needs, made before any work (every large buffer).

The run is refused when the estimate exceeds ``max_memory_gb`` (default: 80% of this
machine's physical memory), or when its covariance matrices alone exceed
``max_covariance_gb``; the message gives the number, the largest items and what to change.
"""

from __future__ import annotations

import math

from torchstereo.config import ConfigError
from torchstereo.io.results import COVARIANCE_MAX_P
from torchstereo.resources import default_budget
from torchstereo.settings import RunSettings
from torchstereo.stats import CovarianceAccumulator

#: p × p float64 matrices the estimator and the results need at once beside the accumulators:
#: the pooled scatter, its eigendecomposition (vectors and workspace), the covariance written
#: to results.h5 and K′'s input. Measured: Stereo_V white noise peaked 577 MB higher at
#: p = 3200 than at p = 1152, 8.1 matrices of the difference with the two accumulators.
ESTIMATE_MATRICES = 6
#: Full-vector matrices of the results of identical views (the tiled covariance and K′):
#: at β = 0, p = 1600 accumulated of 3200, the peak held 3.6 of them beyond the rest.
TILED_MATRICES = 4


PLANS = "ray plans of the renderers"
COVARIANCES = "covariance matrices (moments and estimate)"


def memory_items(settings: RunSettings, points: list, plans: bool = True) -> dict[str, int]:
    """Bytes of every large buffer of the run, by what it holds. With ``plans=False`` the
    renderers' plans are left out, and so not built (seconds for large or oblique rigs)."""
    observer = points[0].observer
    batch = int(settings.batch_size)
    voxels = math.prod(observer.background.shape)
    pixels = math.prod(observer.full_views)
    items = {
        "volume batch (buffer and volumes + signal)": 2 * 4 * batch * voxels,
        "rendered and displayed views of a batch": 3 * 4 * batch * pixels
        + (8 * batch * pixels if observer.channels is not None else 0),
    }
    if plans:
        items[PLANS] = plan_bytes(points)
    if points[0].estimator.classes:
        items[COVARIANCES] = covariance_bytes(settings, points)
        items["readout vectors kept for the interval"] = readout_sample_bytes(settings, points)
    else:
        items.update(analytic_items(observer))
    return items


def plan_bytes(points: list) -> int:
    """The buffers of every distinct renderer, which builds their plans."""
    renderers = {id(point.observer.renderer): point.observer.renderer for point in points}
    return sum(
        buffer.numel() * buffer.element_size()
        for renderer in renderers.values()
        for buffer in renderer.buffers()
    )


def covariance_bytes(settings: RunSettings, points: list) -> int:
    """The float64 moments of every class stream, doubled with paired blocks, plus the
    estimate's working set for the largest of them."""
    from torchstereo.engine.points import stream_sizes

    sizes = stream_sizes(points).values()
    blocks = 2 if settings.paired_blocks or settings.jackknife_blocks else 1
    moments = blocks * sum(CovarianceAccumulator.bytes_needed(p) for p in sizes)
    full = max(point.observer.p for point in points)
    tiled = TILED_MATRICES * 8 * full**2 if full > max(sizes) else 0
    return moments + ESTIMATE_MATRICES * 8 * max(sizes) ** 2 + tiled


def readout_sample_bytes(settings: RunSettings, points: list) -> int:
    """The readout vectors of the first ``estimator.interval_sample`` images of every class
    stream (torchstereo.engine.estimate.sample_rows), counted as float64 (the widest readout)."""
    from torchstereo.engine.estimate import sample_rows
    from torchstereo.engine.points import stream_sizes

    return 8 * sample_rows(points, settings.n_images) * sum(stream_sizes(points).values())


def analytic_items(observer) -> dict[str, int]:
    """Δ and K = U T A K_b Aᵀ Tᵀ U of a linear chain (:meth:`Observer.covariance`)."""
    rows = observer.views * math.prod(observer.image_shape)
    if observer.white_data_variance is not None and observer.p > COVARIANCE_MAX_P:
        return {"signal and template": 3 * 8 * rows}
    items = {"analytic covariance and its pseudo-inverse": 3 * 8 * observer.p**2}
    if observer.white_voxel_variance is None:
        voxels = observer.read_voxel_count()
        items["voxel covariance K_b"] = observer.background.covariance_bytes(voxels)
        items["A (pixels × voxels read) and A K_b"] = 2 * 8 * rows * voxels
        items["pixel covariance A K_b Aᵀ, T and U"] = 3 * 8 * rows * rows
    return items


def check_memory_budget(settings: RunSettings, points: list) -> None:
    """Refuse a run whose buffers would not fit, before any of them is allocated.

    The buffers that follow from the configuration alone are weighed first, so that a run
    they already put over the budget is refused before its plans are built to be weighed.
    """
    items = memory_items(settings, points, plans=False)
    _check_total(settings, points, items)
    matrices = items.get(COVARIANCES, 0)
    if matrices > float(settings.max_covariance_gb) * 1e9:
        raise ConfigError(
            f"{points[0].observer.name}: the covariance matrices of the moments and the estimate "
            f"need {matrices / 1e9:.1f} GB > max_covariance_gb={settings.max_covariance_gb}; set a "
            "region of interest (e.g. roi=8), sweep fewer points per run, or raise "
            "max_covariance_gb if the machine has the memory"
        )
    items[PLANS] = plan_bytes(points)
    _check_total(settings, points, items)


def _check_total(settings: RunSettings, points: list, items: dict[str, int]) -> None:
    total = sum(items.values())
    limit = settings.max_memory_gb
    budget = default_budget() if limit is None else float(limit) * 1e9
    if total > budget:
        largest = sorted(items.items(), key=lambda item: -item[1])[:3]
        detail = ", ".join(f"{name} {size / 1e9:.1f} GB" for name, size in largest)
        where = "max_memory_gb" if limit is not None else "80% of this machine's memory"
        needs = "about" if PLANS in items else "at least"
        raise ConfigError(
            f"{points[0].observer.name}: the run needs {needs} {total / 1e9:.1f} GB ({detail}), "
            f"more than {budget / 1e9:.1f} GB ({where}); lower batch_size, set a region of "
            "interest (roi=...), or raise max_memory_gb if the machine has the memory"
        )
