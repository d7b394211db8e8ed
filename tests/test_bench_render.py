"""``python -m torchstereo.bench render --stages``: the steps it times (the renderer's profiling
hook, Renderer.profile_steps) are the renderer's own."""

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
    steps, images = renderer.profile_steps(volumes)
    assert list(steps)[0] == "transpose" and list(steps)[-1] == "untranspose"
    assert ("pairwise" in steps) == (taps == "slabs")
    for step in steps.values():
        step()
    assert torch.equal(images, renderer(volumes))
    assert renderer.table.pairs == (taps == "slabs")


def test_stages_option_prints_every_step_per_volume(capsys):
    argv = ["--size", "8", "--batch", "4", "--repeats", "1", "--min-seconds", "0"]
    render.main([*argv, "--methods", "mip", "--stages"])
    out = capsys.readouterr().out
    voxels = next(line for line in out.splitlines() if "mip_taps=voxels (" in line)
    assert "µs per volume: transpose" in voxels and "whole call" in voxels
    assert "pairwise" not in voxels
    slabs = next(line for line in out.splitlines() if "mip_taps=slabs (" in line)
    assert "pairwise" in slabs


def test_plans_option_times_building_against_reading_and_restores_the_threshold(capsys):
    from torchstereo.render import plan_cache

    threshold = plan_cache.MIN_BUILD_SECONDS
    argv = ["--size", "8", "--repeats", "1", "--projection", "perspective", "--plans"]
    render.main([*argv, "--methods", "mip", "absorption", "slice", "volume"])
    assert plan_cache.MIN_BUILD_SECONDS == threshold
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line[:1].islower()}
    assert {"mip", "absorption", "volume"} <= set(rows) and "slice" not in rows
    for method in ("mip", "absorption", "volume"):
        built, read, ratio, megabytes = rows[method][1:5]
        assert float(built) > 0 and float(read) > 0 and ratio.endswith("×")
        assert float(megabytes) >= 0
    assert "views/s" not in out  # only construction is timed
