"""The report reads every results file of a folder and writes tables and figures."""

from __future__ import annotations

import csv

import pytest

from torchstereo.config import compose
from torchstereo.report import SUMMARY_FIELDS, main, report
from torchstereo.runner import run

SMALL = ["size=16", "progress=false", "batch_size=100", "log_every=0", "tensorboard=false"]


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    run(
        compose([*SMALL, "observer=stereo_v", "n_images=1200", "+sweep.beta=[0,10]",
                 "+sweep.amplitude=[0.05,0.09]", "paired_blocks=4", "batch_size=150"]),
        output_dir=root / "sweep",
    )  # fmt: skip
    run(compose([*SMALL, "observer=ideal2d_t"]), output_dir=root / "t")
    run(compose([*SMALL, "observer=stereo_2d", "n_images=400"]), output_dir=root / "s2d")
    run(
        compose([*SMALL, "observer=ideal2d_e", "n_images=800", "report_at=[400,800]"]),
        output_dir=root / "e",
    )
    for bits in (3, 8):
        run(
            compose([*SMALL, "observer=stereo_v", "render.beta=10", "n_images=300",
                     "display=quantize", f"display.bits={bits}"]),
            output_dir=root / f"bits{bits}",
        )  # fmt: skip
    return root


def test_report_writes_tables_and_figures(results_dir):
    paths = {p.name for p in report(results_dir)}
    assert {"summary.csv", "gain.csv", "fig10_snr_vs_beta.png", "fig6_convergence.png",
            "fig8_stereo2d_vs_ideal2d.png", "fig11_kprime.png", "fig9_samples.png",
            "fig_sweep_Stereo_V_display_bits.png"} <= paths  # fmt: skip
    rows = list(csv.DictReader(open(results_dir / "summary.csv")))
    assert len(rows) == 4 + 3 + 2
    gains = list(csv.DictReader(open(results_dir / "gain.csv")))
    assert {(float(g["beta"]), float(g["amplitude"])) for g in gains} == {(10, 0.05), (10, 0.09)}
    for g in gains:
        ratio = float(g["snr_beta"]) / float(g["snr_0"])
        assert float(g["gain"]) == pytest.approx(ratio - 1)
        assert float(g["gain_low"]) < float(g["gain"]) < float(g["gain_high"])
        assert int(g["blocks"]) == 4
        assert float(g["gain_low_paired"]) < float(g["gain"]) < float(g["gain_high_paired"])
        # shared backgrounds: the paired interval is the narrower one
        assert float(g["paired_over_unpaired_width"]) < 1


def test_report_command_line(results_dir, tmp_path, capsys):
    assert main([str(results_dir)]) == 0
    assert "summary.csv" in capsys.readouterr().out
    assert main([str(tmp_path)]) == 2  # an empty folder is refused with a message


def test_report_platisa_designs_training_sizes_and_displays(tmp_path):
    platisa = [*SMALL, "experiment=platisa_cho", "channels.n_channels=4", "channels.width=5",
               "background=white", "display=identity", "signal.amplitude=0.07"]  # fmt: skip
    for name in ("sscho", "mscho_b", "vcho"):
        run(compose([*platisa, f"channels={name}", "estimator=theoretical"]),
            output_dir=tmp_path / "exact" / name)  # fmt: skip
        train = ["channels.n_train=300"] if name == "mscho_b" else []
        run(compose([*platisa, f"channels={name}", "n_images=300", *train]),
            output_dir=tmp_path / "sampled" / name)  # fmt: skip
    for n_train in (40, 80):
        run(compose([*platisa, "channels=mscho_a", "n_images=300", f"channels.n_train={n_train}"]),
            output_dir=tmp_path / "training" / f"{n_train}")  # fmt: skip
    run(compose([*SMALL, "experiment=multiview", "render.n_cameras=3", "n_images=1000"]),
        output_dir=tmp_path / "multiview")  # fmt: skip
    paths = {p.name for p in report(tmp_path)}
    assert {"fig_cho_designs.png", "fig_cho_training.png", "fig_displays.png"} <= paths
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert len(rows) == 3 + 3 + 2 + 1  # the template-training runs (<run>/train) are left out
    labels = {row["channels"] for row in rows}
    assert {"ssCHO", "vCHO", "msCHO_b (n_train=300)", "msCHO_a (n_train=40)"} <= labels
    # the design figure keeps every run: the two training sizes of msCHO_a and the n_train of
    # msCHO_b become series of their own instead of being dropped as duplicates
    from torchstereo.figures import cho_design_series
    from torchstereo.report import load_runs

    panels = cho_design_series(load_runs(tmp_path))
    points = [(name, d) for series in panels.values() for name, items in series.items()
              for _, d in items]  # fmt: skip
    assert len(points) == 3 + 3 + 2 and len(set(points)) == len(points)
    sampled = panels["WhiteNoise"]
    assert {
        d for _, d in sampled["unknown_means, 300 images, templates from 40 training images"]
    } == {"msa"}
    assert {d for _, d in sampled["unknown_means, 300 images"]} == {"ss", "v"}


def test_summary_names_every_setting_that_differs(results_dir):
    from scipy.stats import norm

    report(results_dir)
    rows = list(csv.DictReader(open(results_dir / "summary.csv")))
    header = list(rows[0])
    assert header[: len(SUMMARY_FIELDS)] == list(SUMMARY_FIELDS)
    extra = header[len(SUMMARY_FIELDS) :]
    assert extra == sorted(extra) and "display.bits" in extra
    bits = {r["display_bits"] for r in rows if r["display"].startswith("Quantize")}
    assert bits == {"3", "8"}
    assert {r["display"] for r in rows if r["display_bits"] == "3"} == {
        "Quantize(bits=3, rounding=nearest)"
    }
    for row in rows:
        assert (results_dir / row["path"]).is_file()
        assert row["estimator"] and row["seed"] == "0" and row["projection"] == "orthographic"
        low, snr, high = (float(row[k]) for k in ("ci_low", "snr", "ci_high"))
        assert float(row["auc_from_snr_ci_low"]) == pytest.approx(norm.cdf(low / 2**0.5))
        assert float(row["auc_from_snr_ci_high"]) == pytest.approx(norm.cdf(high / 2**0.5))
        assert float(row["auc_from_snr"]) == pytest.approx(norm.cdf(snr / 2**0.5))
        # simulated runs have no test images: no empirical AUC
        assert row["auc"] == row["auc_ci_low"] == row["snr_test"] == ""
        assert float(row["amplitude_data"]) == pytest.approx(float(row["amplitude"]) * 255 / 32)
    stereo = [r for r in rows if r["observer"] == "Stereo_V"]
    assert {int(r["n_absent"]) for r in stereo} == {int(r["n_images"]) for r in stereo}


def test_report_merges_folders_into_out(results_dir, tmp_path, capsys):
    out = tmp_path / "merged"
    assert main([str(results_dir / "sweep"), str(results_dir / "bits3"), "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert len(rows) == 4 + 1
    assert all((out / row["path"]).is_file() for row in rows)
    assert (out / "fig10_snr_vs_beta.png").is_file()
    assert not (results_dir / "sweep" / "summary.csv").exists()
    # a folder given twice, or inside another, is read once
    assert main([str(results_dir), str(results_dir / "sweep"), "--out", str(out)]) == 0
    assert len(list(csv.DictReader(open(out / "summary.csv")))) == 4 + 3 + 2
    capsys.readouterr()
    assert main([str(results_dir / "sweep"), str(results_dir / "t")]) == 2  # where to?
    assert "--out" in capsys.readouterr().err


@pytest.fixture(scope="module")
def given_dir(tmp_path_factory):
    """Two runs on the same given images, one on the pixels (with TensorBoard), one on
    Laguerre–Gauss channels."""
    import numpy as np

    root = tmp_path_factory.mktemp("given")
    rng = np.random.default_rng(21)
    yy, xx = np.mgrid[:6, :6]
    spot = 0.8 * np.exp(-((yy - 2.5) ** 2 + (xx - 2.5) ** 2) / 4)
    np.save(root / "a.npy", rng.normal(size=(300, 6, 6)).astype(np.float32))
    np.save(root / "p.npy", (rng.normal(size=(300, 6, 6)) + spot).astype(np.float32))
    given = ["experiment=user_images", f"images.absent={root / 'a.npy'}",
             f"images.present={root / 'p.npy'}", "progress=false", "batch_size=100"]  # fmt: skip
    run(compose(given), output_dir=root / "runs" / "pixels")
    run(compose([*given, "channels=laguerre_gauss", "tensorboard=false"]),
        output_dir=root / "runs" / "lg")  # fmt: skip
    return root


def test_summary_of_given_images_names_each_auc_once(given_dir):
    from scipy.stats import norm

    from torchstereo.io.results import read_results

    report(given_dir / "runs", given_dir / "report")
    rows = list(csv.DictReader(open(given_dir / "report" / "summary.csv")))
    assert len(rows) == 2
    for row in rows:
        # no renderer: no cameras, projection, β or amplitude the user never gave
        assert row["n_cameras"] == row["projection"] == row["beta"] == ""
        assert row["amplitude"] == row["amplitude_data"] == row["signal_units"] == ""
        stored = read_results(given_dir / "report" / row["path"], datasets=False)
        decision = stored["decision"]
        assert float(row["auc"]) == decision["auc"]  # the empirical AUC of the test images
        assert float(row["auc_ci_low"]) == decision["ci_low"] < decision["auc"]
        assert float(row["auc_ci_high"]) == decision["ci_high"] > decision["auc"]
        assert float(row["snr_test"]) == decision["snr_test"]
        assert float(row["auc_from_snr_test"]) == pytest.approx(
            norm.cdf(decision["snr_test"] / 2**0.5), rel=1e-12
        )
        snr = float(row["snr"])
        assert snr == stored["snr"]["snr"] and snr != float(row["snr_test"])
        assert float(row["auc_from_snr"]) == pytest.approx(norm.cdf(snr / 2**0.5), rel=1e-12)
        assert "auc" not in stored["snr"] and "snr" not in decision


def test_tensorboard_carries_both_aucs_of_given_images(given_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from torchstereo.io.results import read_results

    folder = given_dir / "runs" / "pixels"
    stored = read_results(folder / "results.h5", datasets=False)
    events = EventAccumulator(str(folder / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"decision/auc", "decision/auc_ci_low", "decision/snr_test"} <= tags
    assert "snr/auc_from_snr" in tags and "snr/auc" not in tags
    assert events.Scalars("decision/auc")[-1].value == pytest.approx(
        stored["decision"]["auc"], rel=1e-6
    )
    # the hparams metrics (written beside the scalars: run_name=".")
    assert {"hparam/auc", "hparam/auc_from_snr", "hparam/snr", "hparam/snr_test"} <= tags
    assert events.Scalars("hparam/auc")[-1].value == pytest.approx(
        stored["decision"]["auc"], rel=1e-6
    )
    assert events.Scalars("hparam/auc_from_snr")[-1].value == pytest.approx(
        stored["snr"]["auc_from_snr"], rel=1e-6
    )
