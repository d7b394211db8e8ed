"""Smoke runs of the speed-versus-error and peer benchmarks at tiny sizes, plus known answers for
the helpers they rely on (float32 Chan and naive accumulation, the analytic SNR of a linear S)."""

from __future__ import annotations

import json
import math
import sys

import pytest
import torch

from torchstereo.bench import __main__ as dispatcher
from torchstereo.bench import peer, speed_vs_error, sve_pipeline, sve_precision
from torchstereo.render import Renderer, Rig
from torchstereo.stats import batch_moments
from torchstereo.volumes import Gaussian2D, Gaussian3D, GivenSignal, WhiteNoise, display_to_data

TINY = [
    "--quick",
    "--size",
    "8",
    "--snr-size",
    "6",
    "--batch",
    "8",
    "--repeats",
    "1",
    "--ks",
    "1",
    "2",
]


def test_dispatcher_knows_both_benchmarks():
    assert {"speed_vs_error", "peer"} <= set(dispatcher.BENCHMARKS)


def test_render_part_exact_row_and_backend_twins(capsys):
    rows = speed_vs_error.main([*TINY, "--parts", "render"])["render"]
    out = capsys.readouterr().out
    assert "| S | backend |" in out
    assert len(rows) == 3 * (1 + 2 * 2 * 2)  # 3 methods × (exact + 2 backends × 2 interp × 2 k)
    for row in rows:
        assert row["views_per_s"] > 0
        if row["interpolation"] == "exact":
            assert row["ratio"] == 1.0
            assert row["white_max"] == 0.0 and row["lumpy_max"] == 0.0
    # grid_sample reads the same samples as plan: the same errors against the exact traversal
    plan = {(r["method"], r["interpolation"], r["k"]): r for r in rows if r["backend"] == "plan"}
    for r in rows:
        if r["backend"] == "grid_sample":
            twin = plan[(r["method"], r["interpolation"], r["k"])]
            assert r["white_mean"] == pytest.approx(twin["white_mean"], rel=1e-4, abs=1e-6)
    # trilinear samples blend neighbouring voxels: never the exact traversal's images
    assert all(r["white_mean"] > 0 for r in rows if r["interpolation"] == "trilinear")


def test_figures_keep_the_rows_and_replot_draws_them_again(capsys, tmp_path):
    measured = speed_vs_error.main([*TINY, "--parts", "render", "--figures", str(tmp_path)])
    saved = json.loads((tmp_path / speed_vs_error.ROWS_FILE).read_text())
    assert saved["setup"]["size"] == 8 and saved["setup"]["beta"] == 30.0
    assert saved["render"] == measured["render"]
    capsys.readouterr()
    again = tmp_path / "again"
    replotted = speed_vs_error.main(
        ["--replot", str(tmp_path / speed_vs_error.ROWS_FILE), "--figures", str(again)]
    )
    out = capsys.readouterr().out
    assert "baseline torch.randn" not in out and "wrote" in out  # drawn, nothing timed
    assert replotted["render"] == measured["render"]
    assert (again / "speed_vs_error.png").stat().st_size > 0
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    with pytest.raises(SystemExit, match="not a file written by --figures"):
        speed_vs_error.main(["--replot", str(bad)])


def test_snr_part_paired_and_analytic(capsys):
    rows = speed_vs_error.main([*TINY, "--parts", "snr", "--n-images", "150"])["snr"]
    assert "| background | S |" in capsys.readouterr().out
    for row in rows:
        assert 0.0 <= row["ci_low"] <= row["ci_high"] and row["snr"] >= 0.0
        if row["interpolation"] == "exact":
            assert row["paired_error"] == 0.0
            if row["method"] != "MIP":
                assert row["analytic_error"] == 0.0
        linear = row["method"] != "MIP"
        assert (row["analytic"] is not None) == linear


def test_precision_part_orders_the_accumulators(capsys):
    rows = speed_vs_error.main([*TINY, "--parts", "precision", "--precision-images", "300"])
    rows = {r["accumulator"]: r for r in rows["precision"]}
    chan64 = rows[sve_precision.ACCUMULATORS["float64 Chan"]]
    chan32 = rows[sve_precision.ACCUMULATORS["float32 Chan"]]
    naive32 = rows[sve_precision.ACCUMULATORS["float32 naive"]]
    assert chan64["cov_rel_error"] < 1e-12
    assert chan32["cov_rel_error"] < 1e-5  # a few float32 ulps
    # raw sums at an offset of 4 standard deviations lose digits the centred update keeps
    assert naive32["cov_rel_error"] > 10 * chan32["cov_rel_error"]


def test_convergence_part_ideal2d_truth(capsys, tmp_path):
    result = speed_vs_error.main(
        [
            *TINY,
            "--parts",
            "convergence",
            "--convergence-images",
            "1500",
            "--figures",
            str(tmp_path),
        ]
    )
    ideal = result["convergence"]["Ideal2D_E"]
    # closed form: white noise N(0, 1), the 8 × 8 slice, a′ = 0.05 Gaussian of variance 4
    spot = Gaussian2D(size=8, variance=4.0, amplitude=float(display_to_data(0.05))).image()
    assert ideal["truth"] == pytest.approx(float(spot.double().norm()), rel=1e-6)
    counts = [r["n"] for r in ideal["rows"]]
    assert counts == sorted(counts) and counts[-1] == 1500 and len(counts) > 3
    for row in ideal["rows"]:
        # the exact interval is ±1.96 standard errors wide: the truth lies within 4 of them
        se = (row["ci_high"] - row["ci_low"]) / (2 * 1.96)
        assert abs(row["snr"] - ideal["truth"]) < 4 * se
    widths = [r["half_width_rel"] for r in ideal["rows"]]
    assert widths == sorted(widths, reverse=True)
    assert (tmp_path / "speed_vs_error_convergence.png").stat().st_size > 0


def test_chan_update32_matches_two_pass():
    g = torch.Generator().manual_seed(1)
    x = 128 + 32 * torch.randn(300, 5, generator=g)
    state = None
    for first in range(0, 300, 70):
        state = sve_precision.chan_update32(state, x[first : first + 70])
    ref = batch_moments(x)
    assert state.n == 300
    torch.testing.assert_close(state.mean.double(), ref.mean, rtol=1e-6, atol=0)
    torch.testing.assert_close(state.scatter.double(), ref.scatter, rtol=1e-5, atol=1e-2)


def test_naive_moments_exact_on_integers():
    x = torch.tensor([[1.0, 2.0], [3.0, 6.0], [5.0, 1.0]])
    state = sve_precision.naive_update(None, x[:2], torch.float64)
    state = sve_precision.naive_update(state, x[2:], torch.float64)
    moments = sve_precision.naive_moments(state)
    ref = batch_moments(x)
    assert moments.n == 3
    torch.testing.assert_close(moments.scatter, ref.scatter, rtol=0, atol=1e-12)


def test_analytic_snr_front_slice_at_beta_zero():
    # α = 1 shows the front slice z = D − 1; at β = 0 both views are that slice, which adds no
    # information: SNR = ‖s[D − 1]‖/σ for white noise of variance σ² = 4
    size = 6
    rig = Rig(n_cameras=2, beta=0.0, size=size)
    renderer = Renderer(rig=rig, method="absorption", alpha=1.0)
    s = Gaussian3D(size=size, variance=3.0, amplitude=1.0, center=(size - 2, 2.5, 2.5)).volume()
    covariance = 4.0 * torch.eye(size**3, dtype=torch.float64)
    background = WhiteNoise(size=size, std=2.0)
    result = sve_pipeline.analytic_snr(renderer, background, GivenSignal(s), covariance)
    expected = float(s[-1].double().norm()) / 2.0
    assert result.snr == pytest.approx(expected, rel=1e-9)
    assert result.rank == size * size


def test_peer_without_diffdrr_says_so(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "diffdrr", None)
    monkeypatch.setitem(sys.modules, "diffdrr.renderers", None)
    result = peer.main(
        ["--size", "6", "--batch", "2", "--check", "2", "--repeats", "1", "--min-time", "0"]
    )
    out = capsys.readouterr().out
    assert "DiffDRR NOT MEASURED" in out
    assert result["diffdrr"] is None
    assert [r["name"] for r in result["rows"]][0] == "ours plan exact (default)"


def test_peer_matches_zero_padding_model(capsys):
    pytest.importorskip("diffdrr.renderers")
    result = peer.main(
        [
            "--size",
            "8",
            "--batch",
            "2",
            "--check",
            "3",
            "--repeats",
            "1",
            "--n-points",
            "60",
            "--min-time",
            "0",
        ]
    )
    rows = {r["name"]: r for r in result["rows"]}
    assert rows["ours plan exact (default)"]["max_vs_exact"] == 0.0
    peers = [r for name, r in rows.items() if name.startswith("DiffDRR")]
    assert len(peers) == 3
    for r in peers:
        # DiffDRR = our sample positions read with zero padding and no mask, to rounding
        assert r["max_vs_zero_padded"] < 1e-4
        assert 0.0 < r["outside"] < 1.0
        # zero padding lifts the MIP of all-negative data towards 0
        assert r["neg_mean"] > r["neg_mean_ours"] + 1.0
    matched = rows["DiffDRR matched k=1"]
    assert matched["samples_per_ray"] > 8 and math.isclose(matched["spacing"], 1.0, rel_tol=1e-6)


def test_e2e_times_the_runs_renderer_alone():
    from torchstereo.bench.e2e import isolated_render_rate
    from torchstereo.config import compose

    cfg = compose(["experiment=stereo_v_white", "size=8", "batch_size=4", "render.beta=30"])
    assert isolated_render_rate(cfg, repeats=1) > 0


OVERLAP_TINY = ["--steps", "3", "--batch", "6", "--repeats", "1", "size=8"]


@pytest.mark.parametrize("background", ["white", "lumpy"])
def test_overlap_times_both_orders_and_checks_their_moments(background, capsys):
    from torchstereo.bench import overlap

    threads = torch.get_num_threads()
    medians = overlap.main(["--background", background, *OVERLAP_TINY])
    assert torch.get_num_threads() == threads  # restored
    assert set(medians) == {"sequential", "sequential, 1 thread", "overlapped", "ratio"}
    assert all(value > 0 for value in medians.values())
    assert "moments equal bit for bit" in capsys.readouterr().out
    assert "overlap" in dispatcher.BENCHMARKS


def test_overlap_stops_when_the_generating_thread_makes_other_volumes(monkeypatch):
    import threading

    from torchstereo.bench import overlap

    generate = overlap._generate

    def other_volumes_off_the_main_thread(observer, indices, buffers):
        volumes = generate(observer, indices, buffers)
        if threading.current_thread() is not threading.main_thread():
            volumes[1][0, 0, 0, 0] += 1.0  # one voxel of one signal-present volume
        return volumes

    monkeypatch.setattr(overlap, "_generate", other_volumes_off_the_main_thread)
    with pytest.raises(SystemExit, match="changed the moments"):
        overlap.main(OVERLAP_TINY)


def test_e2e_interval_cost_runs_both_variants(tmp_path, capsys):
    import argparse

    from torchstereo.bench.e2e import interval_cost

    options = argparse.Namespace(
        n_images=300, beta=30.0, device="cpu", repeats=1, overrides=["size=8", "batch_size=150"]
    )
    ratio = interval_cost(options, "lumpy", tmp_path)
    line = capsys.readouterr().out
    assert "with the valid interval" in line and "without" in line and ratio > 0
    assert {p.name for p in tmp_path.iterdir()} == {"lumpy-with0", "lumpy-without0"}
