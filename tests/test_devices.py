"""torchstereo.devices.to_device: host-to-device copies that do not wait for the device."""

from __future__ import annotations

import pytest
import torch

from torchstereo.devices import to_device


def test_on_the_cpu_it_converts_and_keeps_the_tensor():
    x = torch.arange(6, dtype=torch.float64).reshape(2, 3)
    assert to_device(x, "cpu") is x
    y = to_device(x, torch.device("cpu"), torch.float32)
    assert y.dtype == torch.float32 and torch.equal(y, x.float())


def test_to_another_device_the_copy_does_not_block(monkeypatch):
    calls = []
    real_to = torch.Tensor.to

    def recorded(self, *args, **kwargs):
        calls.append((self.dtype, args, kwargs))
        return real_to(self, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "to", recorded)
    x = torch.arange(4, dtype=torch.float64)
    y = to_device(x, "meta", torch.float32)
    assert y.device.type == "meta" and y.dtype == torch.float32
    # converted on the host first, then one non-blocking copy
    assert calls == [
        (torch.float64, (torch.float32,), {}),
        (torch.float32, (torch.device("meta"),), {"non_blocking": True}),
    ]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_to_cuda_it_goes_through_page_locked_memory():
    x = torch.randn(1000)
    y = to_device(x, "cuda")
    torch.cuda.synchronize()
    assert y.is_cuda and torch.equal(y.cpu(), x)
