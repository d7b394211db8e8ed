"""``bench startup`` times fresh interpreters beside the import baseline."""

from __future__ import annotations

from torchstereo.bench import startup


def test_startup_times_help_beside_the_baseline(capsys):
    out = startup.main(["--only", "help", "--repeats", "1"])
    text = capsys.readouterr().out
    assert set(out) == {"baseline_s", "--help"}
    assert out["baseline_s"] > 0 and out["--help"]["seconds"] > 0
    assert out["--help"]["ratio"] == out["--help"]["seconds"] / out["baseline_s"]
    assert "| help | `--help` |" in text and "| 0 |" in text  # exit code 0
