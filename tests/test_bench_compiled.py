"""The kernels fused by torch.compile that the benchmarks measure: checked before compiling,
reported as not measured where no kernel can be built, and (slow: each compiles) pixel-exact
against the plan and within the round-off bound of the direct blob sum."""

from __future__ import annotations

import pytest
import torch

from torchstereo.bench import _compiled, render, speed_vs_error
from torchstereo.random import volume_generators
from torchstereo.render import Renderer, Rig
from torchstereo.volumes import ClusteredLumpy


def _refuse_to_compile(*args, **kwargs):
    raise RuntimeError("no C++ compiler on this machine\nsecond line")


def test_compile_problem_is_one_line_naming_the_failure(monkeypatch):
    monkeypatch.setattr(torch, "compile", _refuse_to_compile)
    assert _compiled.compile_problem() == "RuntimeError: no C++ compiler on this machine"


def test_bench_render_says_not_measured_without_a_compiler(monkeypatch, capsys):
    monkeypatch.setattr(torch, "compile", _refuse_to_compile)
    argv = ["--size", "8", "--batch", "4", "--repeats", "1", "--min-seconds", "0"]
    render.main([*argv, "--methods", "mip", "--compiled"])
    out = capsys.readouterr().out
    line = "exact MIP fused by torch.compile: NOT MEASURED (RuntimeError: no C++ compiler"
    assert line in out


def test_clustered_part_says_not_measured_without_a_compiler(monkeypatch, capsys):
    monkeypatch.setattr(torch, "compile", _refuse_to_compile)
    argv = ["--quick", "--size", "8", "--batch", "2", "--repeats", "1", "--parts", "clustered"]
    rows = speed_vs_error.main([*argv, "--compiled"])["clustered"]
    assert [r["setting"] for r in rows][-1] == "float32, tail cut at R = 32"
    assert "fused by torch.compile: NOT MEASURED (RuntimeError" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(method="mip", mip_taps="slabs"), "mip_taps='voxels'"),
        (dict(method="minip", mip_taps="voxels"), "exact MIP"),
        (dict(method="mip", mip_taps="plan"), "rows_voxels"),
    ],
)
def test_compiled_mip_refuses_other_renderers_before_compiling(monkeypatch, kwargs, match):
    monkeypatch.setattr(torch, "compile", _refuse_to_compile)  # must not be reached
    renderer = Renderer(rig=Rig(n_cameras=2, beta=30.0, size=8), **kwargs)
    with pytest.raises(ValueError, match=match):
        _compiled.compiled_mip(renderer, "direct")


def test_compiled_mip_names_its_formulations(monkeypatch):
    monkeypatch.setattr(torch, "compile", _refuse_to_compile)
    renderer = Renderer(rig=Rig(n_cameras=2, beta=30.0, size=8), method="mip", mip_taps="voxels")
    with pytest.raises(ValueError, match=r"formulation must be one of \('direct', 'table'\)"):
        _compiled.compiled_mip(renderer, "fused")


def _skip_without_compiler() -> None:
    problem = _compiled.compile_problem()
    if problem is not None:
        pytest.skip(f"torch.compile cannot build a CPU kernel here: {problem}")


@pytest.mark.slow
@pytest.mark.parametrize("formulation", _compiled.MIP_FORMULATIONS)
def test_compiled_mip_is_pixel_exact_against_the_plan(formulation):
    _skip_without_compiler()
    gen = torch.Generator().manual_seed(3)
    for size, beta in ((8, 10.0), (12, 30.0), (16, 60.0)):
        rig = Rig(n_cameras=2, beta=beta, size=size)
        volumes = torch.randn(5, size, size, size, generator=gen)
        exact = Renderer(rig=rig, method="mip", mip_taps="plan")(volumes)
        voxels = Renderer(rig=rig, method="mip", mip_taps="voxels")
        assert torch.equal(_compiled.compiled_mip(voxels, formulation)(volumes), exact)


@pytest.mark.slow
def test_compiled_blob_sum_within_the_round_off_bound_of_the_direct_sum():
    _skip_without_compiler()
    texture = ClusteredLumpy(size=10, k_bar=3.0, n_bar=6.0, amplitude=0.5)
    blobs = [texture.draw_blobs(g) for g in volume_generators(7, 0, range(3))]
    blobs.append((torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0, 3, 3)))  # no blobs
    fused = _compiled.compiled_blob_sum(texture)(blobs)
    assert torch.equal(fused[-1], torch.zeros(texture.shape))
    for (positions, rotations), volume in zip(blobs[:-1], fused[:-1], strict=True):
        reference = texture.reference(positions, rotations)
        bound = texture.rounding_bound(positions.shape[0], float(reference.abs().max()))
        error = float((volume.double() - reference).abs().max())
        assert 0.0 < error <= bound


def test_first_call_reports_a_kernel_that_fails_in_one_line():
    def broken(x):
        raise RuntimeError("C++ compile error: something\nlong log")

    seconds, failure = _compiled.first_call(broken, torch.ones(2))
    assert seconds != seconds  # nan
    assert failure == "RuntimeError: C++ compile error: something"
    seconds, failure = _compiled.first_call(lambda x: x + 1, torch.ones(2))
    assert failure is None and seconds >= 0.0


def test_bench_render_drops_a_formulation_whose_kernel_fails(monkeypatch, capsys):
    monkeypatch.setattr(_compiled, "compile_problem", lambda: None)

    def failing(renderer, formulation):
        def render(volumes):
            raise RuntimeError(f"{formulation} did not build")

        return render

    monkeypatch.setattr(_compiled, "compiled_mip", failing)
    argv = ["--size", "8", "--batch", "4", "--repeats", "1", "--min-seconds", "0"]
    render.main([*argv, "--methods", "mip", "--compiled"])
    out = capsys.readouterr().out
    assert "torch.compile, direct: NOT MEASURED (RuntimeError: direct did not build)" in out
    assert "torch.compile, table: NOT MEASURED (RuntimeError: table did not build)" in out
    assert "default taps (eager)" in out and "baseline" in out
