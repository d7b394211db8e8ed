"""``bench startup`` times fresh interpreters beside the import baseline."""

from __future__ import annotations

import pytest

from torchstereo.bench import startup


def test_startup_times_help_beside_the_baseline(capsys):
    out = startup.main(["--only", "help", "--repeats", "1"])
    text = capsys.readouterr().out
    assert set(out) == {"baseline_s", "--help"}
    assert out["baseline_s"] > 0 and out["--help"]["seconds"] > 0
    assert out["--help"]["ratio"] == out["--help"]["seconds"] / out["baseline_s"]
    assert "| help | `--help` |" in text and "| 0 |" in text  # exit code 0


def test_an_unknown_group_is_refused_before_anything_runs(capsys):
    with pytest.raises(SystemExit) as stop:
        startup.main(["--only", "minimum", "--repeats", "1"])
    assert stop.value.code == 2
    assert "unknown group(s) ['minimum']" in capsys.readouterr().err
