"""Start-up: a run loads only the libraries it uses.

``scipy.stats`` and ``scipy.integrate`` take about as long to import as torch's operator
registrations (0.4–0.8 s each on a 2-core CPU), and the paper's run (unknown means, exact
interval by ``scipy.special`` and ``scipy.optimize``) needs neither, so they are imported
inside the functions that use them. The run is made in a fresh interpreter, because this test
session has imported everything already.
"""

from __future__ import annotations

import json
import subprocess
import sys

SLOW_TO_IMPORT = ("scipy.stats", "scipy.integrate")
#: p = 2 · 8 · 8 = 128 needs at least 130 images with a known Δ
TINY = ("size=8", "n_images=150", "batch_size=50", "tensorboard=false", "progress=false")

SCRIPT = f"""
import json, sys
from torchstereo.config import compose
from torchstereo.runner import run
result = run(compose(sys.argv[2:]), output_dir=sys.argv[1])
loaded = sorted(name for name in {SLOW_TO_IMPORT!r} if name in sys.modules)
print(json.dumps({{"snr": float(result.snr["snr"]), "loaded": loaded}}))
"""


def _fresh_run(tmp_path, *overrides: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path), *overrides],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_paper_run_never_imports_scipy_stats_or_integrate(tmp_path):
    report = _fresh_run(tmp_path / "white", "experiment=stereo_v_white", *TINY)
    assert report["snr"] > 0
    assert report["loaded"] == []


def test_a_run_that_needs_scipy_stats_still_gets_it(tmp_path):
    # the known-difference interval is a χ² quantile (scipy.stats.chi2), imported on first use
    report = _fresh_run(
        tmp_path / "known",
        "experiment=stereo_v_white",
        "estimator=known_difference",
        "render.method=sum",
        *TINY,
    )
    assert report["snr"] > 0
    assert "scipy.stats" in report["loaded"]
