"""Seven configurations' SNR and interval as JSON, for the checkout on ``PYTHONPATH``.

    PYTHONPATH=<checkout A> python docs/same_numbers.py > a.json
    PYTHONPATH=<checkout B> python docs/same_numbers.py > b.json

then compare the two files: a redesign that should not change the numbers gives equal values
(docs/RESULTS.md, "One core under both front doors").
"""

from __future__ import annotations

import json
import logging
import tempfile

SMALL = ["tensorboard=false", "progress=false"]
CASES = {
    "stereo_v_white_b0": ["experiment=stereo_v_white", "render.beta=0", "n_images=3000"],
    "stereo_v_white_b30": ["experiment=stereo_v_white", "render.beta=30", "n_images=3000"],
    "stereo_v_lumpy_b0": ["experiment=stereo_v_lumpy", "render.beta=0", "n_images=3000"],
    "stereo_v_lumpy_b30": ["experiment=stereo_v_lumpy", "render.beta=30", "n_images=3000"],
    "ideal2d_convergence": [
        "experiment=ideal2d_convergence", "n_images=8000", "report_at=[2000,4000,8000]",
    ],
    "fig10": [
        "experiment=fig10", "n_images=3000", "sweep.beta=[0.0,20.0]", "sweep.amplitude=[0.07]",
    ],
}  # fmt: skip


def main() -> None:
    from torchstereo import compose, run

    logging.disable(logging.CRITICAL)
    out = {}
    for name, overrides in CASES.items():
        with tempfile.TemporaryDirectory() as folder:
            snr = run(compose([*overrides, *SMALL]), output_dir=folder).snr
        points = {name: snr} if "snr" in snr else {f"{name}:{k}": v for k, v in snr.items()}
        for point, attrs in points.items():
            out[point] = {key: attrs[key] for key in ("snr", "ci_low", "ci_high")}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
