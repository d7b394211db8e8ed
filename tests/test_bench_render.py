"""``python -m torchstereo.bench render --stages``: the steps it times are the renderer's own."""

from __future__ import annotations

import pytest
import torch

from torchstereo.bench import render
from torchstereo.render import Renderer, Rig


@pytest.mark.parametrize("taps", ["voxels", "slabs"])
@pytest.mark.parametrize("method", ["mip", "minip"])
def test_table_steps_in_order_make_the_renderers_images(taps, method):
    rig = Rig(n_cameras=2, beta=30.0, size=9)
    renderer = Renderer(rig=rig, method=method, mip_taps=taps, chunk_bytes=60_000)
    volumes = torch.randn(3, 9, 9, 9, generator=torch.Generator().manual_seed(1))
    steps, images = render._table_steps(renderer, volumes)
    assert list(steps)[0] == "transpose" and list(steps)[-1] == "untranspose"
    assert ("pairwise" in steps) == (taps == "slabs")
    for step in steps.values():
        step()
    assert torch.equal(images.view(3, 2, 9, 9), renderer(volumes))


def test_stages_option_prints_every_step_per_volume(capsys):
    argv = ["--size", "8", "--batch", "4", "--repeats", "1", "--min-seconds", "0"]
    render.main([*argv, "--methods", "mip", "--stages"])
    out = capsys.readouterr().out
    voxels = next(line for line in out.splitlines() if "mip_taps=voxels (" in line)
    assert "µs per volume: transpose" in voxels and "whole call" in voxels
    assert "pairwise" not in voxels
    slabs = next(line for line in out.splitlines() if "mip_taps=slabs (" in line)
    assert "pairwise" in slabs
