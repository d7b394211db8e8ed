"""``bench gpu``: a clear exit without CUDA; its per-stage timing runs the Observer's stages."""

from __future__ import annotations

import argparse

import pytest
import torch

from torchstereo.bench import gpu


def test_without_cuda_it_says_so_and_exits_2(monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as stop:
        gpu.main([])
    assert stop.value.code == 2
    assert "no CUDA device" in capsys.readouterr().out


def test_per_stage_times_every_stage_of_the_observer():
    options = argparse.Namespace(
        background="white", n_images=400, beta=30.0, batch_size=50, overrides=["size=8"]
    )
    for rng in ("philox", "mt19937"):
        options.rng = rng
        stages = gpu.per_stage(options, batches=2, device="cpu")
        assert list(stages) == ["generate", "render", "display", "readout", "accumulate"]
        assert all(seconds > 0 for seconds in stages.values())


def test_host_syncs_reports_each_waiting_operation_after_the_warm_up(monkeypatch):
    import warnings

    from torchstereo.stats import CovarianceAccumulator

    options = argparse.Namespace(
        background="white",
        n_images=400,
        beta=30.0,
        batch_size=50,
        overrides=["size=8"],
        rng="philox",
    )
    modes = []
    assert gpu.host_syncs(options, batches=2, device="cpu", set_mode=modes.append) == []
    assert modes == ["warn", "default"] * 3  # the mode is restored after every step
    update = CovarianceAccumulator.update

    def waiting_update(self, x, **kwargs):
        warnings.warn(gpu.SYNC_WARNING + " (as PyTorch words it)", stacklevel=1)
        warnings.warn("an unrelated remark", stacklevel=1)
        return update(self, x, **kwargs)

    monkeypatch.setattr(CovarianceAccumulator, "update", waiting_update)
    found = gpu.host_syncs(options, batches=2, device="cpu", set_mode=lambda mode: None)
    assert len(found) == 2 and all(place.startswith(__file__) for place in found)
