"""The Observer: one chain of stages as an nn.Module; its analytic moments and device placement."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from torchstereo import compose
from torchstereo.engine.grid import build_points
from torchstereo.engine.loop import StreamingLoop
from torchstereo.observer import Observer
from torchstereo.stages import (
    BackgroundStage,
    DisplayStage,
    ReadoutStage,
    RendererStage,
    SignalStage,
)

SMALL = ["size=8", "progress=false", "tensorboard=false", "log_every=0"]


def _settings(cfg):
    from torchstereo.settings import RunSettings

    return RunSettings.from_config(cfg)


def observer_for(*overrides: str) -> Observer:
    return Observer.from_config(compose([*SMALL, *overrides]))


def dense_renderer_matrix(observer: Observer) -> torch.Tensor:
    """A (pixels × voxels) by rendering every unit voxel: another route than ``matrix()``."""
    shape = observer.background.shape
    n = math.prod(shape)
    basis = torch.eye(n, dtype=torch.float32).reshape(n, *shape)
    views = torch.cat([observer.renderer(chunk) for chunk in basis.split(128)])
    return views.reshape(n, -1).T.double()


@pytest.mark.parametrize(
    "overrides",
    [
        ["observer=stereo_v", "render.beta=10"],
        ["observer=ideal2d_e"],
        ["observer=ideal3d", "roi=4"],
        ["observer=stereo_v", "channels=laguerre_gauss", "channels.n_channels=3"],
        ["experiment=platisa_cho", "channels=vcho", "channels.n_channels=2"],
        ["display=crosstalk", "render.beta=20"],
    ],
)
def test_every_stage_states_its_capabilities(overrides):
    observer = observer_for(*overrides)
    assert isinstance(observer.background, BackgroundStage)
    assert isinstance(observer.signal, SignalStage)
    assert isinstance(observer.renderer, RendererStage)
    assert isinstance(observer.display, DisplayStage)
    assert observer.channels is None or isinstance(observer.channels, ReadoutStage)
    vectors = observer(torch.arange(3), seed=1, cls="present")
    assert vectors.shape == (3, observer.p_accumulated)


def test_forward_is_the_chain_of_its_stages():
    observer = observer_for("render.beta=10")
    indices = torch.tensor([4, 0, 7])
    volumes = observer.background.sample(indices, 5, stream=1)
    views = observer.renderer(volumes + observer.signal.volume())
    expected = views.reshape(3, -1)
    torch.testing.assert_close(observer(indices, seed=5, cls="present"), expected, rtol=0, atol=0)
    assert observer.p == observer.p_accumulated == 2 * 8 * 8


def test_identical_views_are_read_once():
    observer = observer_for("render.beta=0")
    assert observer.views_identical and observer.p == 128 and observer.p_accumulated == 64
    volumes = observer.background.sample(range(2), 0, stream=0)
    first_view = observer.renderer(volumes)[:, 0].reshape(2, -1)
    assert torch.equal(observer(range(2), seed=0), first_view)
    noisy = observer_for("render.beta=0", "channels=dense_dog", "channels.internal_noise_std=0.1")
    assert not noisy.views_identical  # independent noise per view


def test_delta_is_computed_once_and_equals_the_rendered_signal():
    observer = observer_for("render=absorption", "render.alpha=0.3", "render.beta=20",
                            "estimator=known_difference")  # fmt: skip
    first = observer.delta()
    assert observer.delta() is first  # cached, not re-rendered at each evaluation
    a = dense_renderer_matrix(observer)
    expected = a @ observer.signal.volume().reshape(-1).double()
    torch.testing.assert_close(first, expected, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "overrides",
    [
        ["observer=ideal2d_t", "background=lumpy"],
        ["render=absorption", "render.alpha=0.5", "render.beta=30", "background=lumpy"],
        ["render=absorption", "render.beta=30", "display=crosstalk", "background=lumpy"],
        ["observer=ideal2d_t", "channels=laguerre_gauss", "channels.n_channels=3"],
    ],
)
def test_covariance_is_a_k_a_transpose_computed_another_way(overrides):
    observer = observer_for(*overrides, "estimator=theoretical")
    n = math.prod(observer.background.shape)
    k_voxels = observer.background.covariance(torch.arange(n))
    a = dense_renderer_matrix(observer)
    expected = a @ k_voxels @ a.T
    if not observer.display.is_identity:
        shape = (observer.views, *observer.image_shape)
        t = observer.display.matrix(shape).to_dense()
        expected = t @ expected @ t.T
    if observer.channels is not None:
        u = observer.channels.matrix((observer.views, *observer.image_shape))
        expected = u.T @ expected @ u
    got = observer.covariance()
    assert got.shape == (observer.p, observer.p) and got.dtype == torch.float64
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-7 * float(expected.abs().max()))


def test_analytic_moments_are_refused_for_a_nonlinear_chain():
    mip = observer_for("render.beta=30")
    assert not mip.is_linear and not mip.knows_delta
    with pytest.raises(ValueError, match="linear"):
        mip.covariance()
    with pytest.raises(ValueError, match="non-linear"):
        mip.delta()


def _tensors_of(module: torch.nn.Module):
    yield from module.buffers()
    yield from module.parameters()


@pytest.mark.parametrize(
    "overrides",
    [
        ["render.beta=30"],
        ["observer=ideal2d_e", "display=stereo_lcd"],
        ["channels=dense_dog", "channels.internal_noise_std=0.2", "render.beta=10"],
    ],
)
def test_to_moves_every_buffer_and_the_delta(overrides):
    observer = observer_for(*overrides).to("meta")
    assert observer.device.type == "meta"
    assert all(t.device.type == "meta" for t in _tensors_of(observer))
    assert observer.signal_values.device.type == "meta"


class _OneRank(SimpleNamespace):
    """What the streaming loop needs of a Fabric: one rank on ``device``."""

    def __init__(self, device: str) -> None:
        super().__init__(global_rank=0, world_size=1, device=torch.device(device))


def _watch_blocking_copies(monkeypatch) -> list[str]:
    """Records every ``Tensor.to`` from the CPU to another device made without
    ``non_blocking=True`` (on CUDA such a copy waits for the device), by its caller's line."""
    import traceback

    found: list[str] = []
    real_to = torch.Tensor.to

    def watched(self, *args, **kwargs):
        result = real_to(self, *args, **kwargs)
        if self.device.type == "cpu" and result.device.type != "cpu":
            if not kwargs.get("non_blocking", False):
                caller = traceback.extract_stack(limit=2)[0]
                found.append(f"{caller.filename}:{caller.lineno}")
        return result

    monkeypatch.setattr(torch.Tensor, "to", watched)
    return found


@pytest.mark.parametrize(
    "overrides",
    [
        ["render.beta=10", "paired_blocks=2"],
        ["background.rng=philox", "render.beta=30"],
        ["background=lumpy", "render.beta=30"],
        ["background=clustered_lumpy", "render.beta=30"],
        ["render=absorption", "render.alpha=0.5", "render.beta=20"],
        ["display=stereo_lcd", "render.beta=10"],
        ["display=noise", "render.beta=10"],
        ["channels=dense_dog", "channels.internal_noise_std=0.2", "render.beta=10"],
        ["observer=ideal2d_e"],
    ],
)
def test_stream_state_lives_on_the_observer_device(tmp_path, monkeypatch, overrides):
    """The whole step, the Chan update included, runs on the meta device, whose tensors hold
    no values: any copy to the host inside the loop (``.item()``, ``bool``, ``float``,
    ``.cpu()``, ``.tolist()``) would raise here, so on a GPU the loop never waits for one."""
    from torchstereo.stats import moments

    seen = []
    real_update_ = moments.chan_update_

    def placed_update_(scatter, n, mean, x, **options):
        seen.append({scatter.device.type, mean.device.type, x.device.type})
        return real_update_(scatter, n, mean, x, **options)

    monkeypatch.setattr(moments, "chan_update_", placed_update_)
    cfg = compose([*SMALL, *overrides, "n_images=400", "batch_size=20"])
    point = build_points(cfg, tmp_path)[0]
    point.observer.to("meta")
    loop = StreamingLoop(_OneRank("meta"), [point], _settings(cfg), tmp_path, run_fingerprint="t")
    assert loop.buffer.device.type == "meta"
    indices = torch.arange(20)
    blocking = _watch_blocking_copies(monkeypatch)
    loop.process(indices)  # sample → render → display → readout → update, all on meta
    assert blocking == []  # what comes from the host is copied without waiting (devices.py)
    tensors = list(loop.state.tensors())
    assert tensors and all(t.device.type == "meta" for t in tensors)
    # every accumulated class's batch met its moments on meta (Ideal2D_E: signal-absent only)
    assert seen == [{"meta"}] * len(loop.classes) and len(loop.classes) >= 1


def test_stream_state_round_trips_through_its_state_dict(tmp_path):
    cfg = compose([*SMALL, "render.beta=10", "n_images=400", "batch_size=20"])
    point = build_points(cfg, tmp_path)[0]
    loop = StreamingLoop(_OneRank("cpu"), [point], _settings(cfg), tmp_path, run_fingerprint="t")
    loop.process(torch.arange(20))
    saved = loop.state.state_dict()
    again = StreamingLoop(
        _OneRank("cpu"), [point], _settings(cfg), tmp_path, run_fingerprint="t"
    ).state.load_state_dict(saved)
    for name, acc in loop.state.accumulators.items():
        assert torch.equal(again.accumulators[name].scatter, acc.scatter)
        assert again.accumulators[name].n == acc.n == 20
    assert torch.equal(again.samples["absent/beta=10"], loop.state.samples["absent/beta=10"])


def test_white_shortcut_only_where_pixels_are_distinct_voxels():
    one_camera = observer_for("observer=ideal2d_t")
    assert one_camera.reads_distinct_voxels() and one_camera.white_data_variance == 1.0
    two_cameras = observer_for("observer=ideal2d_t", "render.n_cameras=2")
    assert two_cameras.renderer.selects_voxels and not two_cameras.reads_distinct_voxels()
    assert two_cameras.white_data_variance is None
    # Two identical slice views: K = [[I, I], [I, I]], whose pseudo-inverse halves ΔᵀΔ per view.
    from torchstereo.stats import snr_theoretical

    result = snr_theoretical(two_cameras.delta(), two_cameras.covariance())
    single = snr_theoretical(one_camera.delta(), one_camera.covariance())
    assert result.snr == pytest.approx(single.snr, rel=1e-9) and result.rank == 64


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(method="mip"),  # the per-volume table
        dict(method="mip", mip_taps="plan"),
        dict(method="absorption", alpha=0.3),
        dict(method="mip", backend="grid_sample", interpolation="nearest"),
        dict(method="slice", n_cameras=1, beta=0.0),
    ],
)
def test_render_batch_splits_between_threads_bitwise(kwargs):
    """The run loop renders a CPU batch in one contiguous range per thread: the same images
    bit for bit as one call, and one call for a batch too small to split."""
    from torchstereo.observer import RENDER_MIN_PER_THREAD, render_batch
    from torchstereo.render import Renderer, Rig

    rig_keys = {"n_cameras": 2, "beta": 20.0, "size": 12}
    rig_keys.update({k: kwargs.pop(k) for k in ("n_cameras", "beta") if k in kwargs})
    renderer = Renderer(rig=Rig(**rig_keys), **kwargs)
    volumes = torch.randn(
        2 * RENDER_MIN_PER_THREAD + 5, 12, 12, 12, generator=torch.Generator().manual_seed(1)
    )
    assert torch.equal(render_batch(renderer, volumes), renderer(volumes))
    small = volumes[: RENDER_MIN_PER_THREAD - 1]
    assert torch.equal(render_batch(renderer, small), renderer(small))


def _render_from_threads(renderer, volumes, sizes, expected) -> list:
    """Four threads each render batches of the ``sizes`` in turn; what went wrong."""
    import threading

    failures: list = []

    def work(offset: int) -> None:
        try:
            for i in range(30):
                n = sizes[(i + offset) % len(sizes)]
                if not torch.equal(renderer(volumes[:n]), expected[n]):
                    failures.append(("images differ", n))
        except Exception as error:  # noqa: BLE001 - reported below
            failures.append(error)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return failures


def test_renderer_caches_survive_threads_rendering_at_once():
    """Threads rendering batches of different sizes at once (new chunk sizes replace cached
    index tables) all get their exact images; and a cached value is returned as built even
    when another thread replaces the cache of its kind meanwhile."""
    from torchstereo.render import Renderer, Rig

    for kwargs in (dict(method="mip"), dict(method="absorption", alpha=0.5)):
        renderer = Renderer(rig=Rig(n_cameras=2, beta=30.0, size=10), chunk_bytes=40_000, **kwargs)
        volumes = torch.randn(37, 10, 10, 10, generator=torch.Generator().manual_seed(2))
        sizes = (37, 11, 5, 23, 1, 30)
        expected = {n: Renderer(rig=renderer.rig, **kwargs)(volumes[:n]) for n in sizes}
        failures = _render_from_threads(renderer, volumes, sizes, expected)
        assert not failures, failures[:3]

    from torchstereo.render._kernels import Cache

    cache = Cache()  # the renderer's kernels keep their per-chunk tables in one of these

    def build_while_another_thread_inserts():
        cache.get(("table_rows", -1, "other"), lambda: torch.zeros(1))
        return torch.ones(1)

    got = cache.get(("table_rows", -2, "mine"), build_while_another_thread_inserts)
    assert torch.equal(got, torch.ones(1))
    assert cache.get(("table_rows", -2, "mine"), lambda: torch.zeros(1)).item() == 1.0


class _TwoRanks(SimpleNamespace):
    """Rank 0 of two: ``all_reduce`` sums this rank's flag with the other rank's, which has
    seen Ctrl-C from step ``other_stops_at`` on; ``in_place`` as NCCL and gloo do, or not."""

    def __init__(self, other_stops_at: int, in_place: bool) -> None:
        super().__init__(global_rank=0, world_size=2, device=torch.device("cpu"))
        self.calls, self.other_stops_at, self.in_place = 0, other_stops_at, in_place

    def all_reduce(self, tensor, reduce_op):
        assert reduce_op == "sum"
        other = 1.0 if self.calls >= self.other_stops_at else 0.0
        self.calls += 1
        if self.in_place:
            return tensor.add_(other)
        return tensor + other


@pytest.mark.parametrize("in_place", [True, False])
def test_ranks_stop_one_step_after_any_rank_sees_ctrl_c(tmp_path, in_place):
    """Each step reads the sum of the step before (so the device keeps one step queued), and
    every rank stops after the same step: the first after the one in which any rank saw it."""
    from torchstereo.engine.loop import StreamingLoop

    cfg = compose([*SMALL, "n_images=400", "batch_size=20"])
    point = build_points(cfg, tmp_path)[0]
    for this_rank_at, other_rank_at in ((3, 99), (99, 3), (3, 3), (0, 99)):
        fabric = _TwoRanks(other_rank_at, in_place)
        loop = StreamingLoop(fabric, [point], _settings(cfg), tmp_path, run_fingerprint="t")
        interrupt = SimpleNamespace(requested=False)
        stops = []
        for step in range(8):
            interrupt.requested = step >= this_rank_at
            stops.append(loop._stop_requested(interrupt, step))
        first = min(this_rank_at, other_rank_at)
        assert stops == [step > first for step in range(8)]
        assert fabric.calls == 8  # one collective per step on every rank, stop or not
