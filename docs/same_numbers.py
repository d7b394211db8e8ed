"""Seven configurations' SNR and interval as JSON, for the checkout on ``PYTHONPATH``.

    PYTHONPATH=<checkout A> python docs/same_numbers.py > a.json
    PYTHONPATH=<checkout B> python docs/same_numbers.py > b.json

then compare the two files: a redesign that should not change the numbers gives equal values
(docs/RESULTS.md, "One core under both front doors").
"""

import json, sys, tempfile, logging

logging.disable(logging.CRITICAL)
from torchstereo import compose, run

CASES = {
    "stereo_v_white_b0": ["experiment=stereo_v_white", "render.beta=0", "n_images=3000"],
    "stereo_v_white_b30": ["experiment=stereo_v_white", "render.beta=30", "n_images=3000"],
    "stereo_v_lumpy_b0": ["experiment=stereo_v_lumpy", "render.beta=0", "n_images=3000"],
    "stereo_v_lumpy_b30": ["experiment=stereo_v_lumpy", "render.beta=30", "n_images=3000"],
    "ideal2d_convergence": [
        "experiment=ideal2d_convergence",
        "n_images=8000",
        "report_at=[2000,4000,8000]",
    ],
    "fig10": [
        "experiment=fig10",
        "n_images=3000",
        "sweep.beta=[0.0,20.0]",
        "sweep.amplitude=[0.07]",
    ],
}
out = {}
for name, overrides in CASES.items():
    with tempfile.TemporaryDirectory() as d:
        r = run(compose([*overrides, "tensorboard=false", "progress=false"]), output_dir=d)
        snr = r.snr
        if "snr" in snr:
            out[name] = {k: snr[k] for k in ("snr", "ci_low", "ci_high")}
        else:
            for point, attrs in snr.items():
                out[f"{name}:{point}"] = {k: attrs[k] for k in ("snr", "ci_low", "ci_high")}
print(json.dumps(out))
