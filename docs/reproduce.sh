#!/usr/bin/env bash
# Regenerates every number and figure in docs/RESULTS.md from a clean checkout.
# Usage: bash docs/reproduce.sh [OUT]   (default OUT=outputs/paper; prints wall times)
set -euo pipefail
out=${1:-outputs/paper}
mkdir -p "$out"
timed() {  # timed NAME COMMAND...: run, and append "NAME seconds" to $out/wall_times.txt
    local name=$1; shift
    local start=$SECONDS
    "$@"
    echo "$name $((SECONDS - start))" | tee -a "$out/wall_times.txt"
}
common=(progress=false)  # finished runs in OUT are read back, not recomputed

# Fig. 10 / 11: Stereo_V, 4 β × 5 a′ per background, 30,000 + 30,000 images per point.
timed fig10_white python -m torchstereo experiment=fig10 background=white "${common[@]}" \
    hydra.run.dir="$out/fig10/white"
timed fig10_lumpy python -m torchstereo experiment=fig10 background=lumpy "${common[@]}" \
    hydra.run.dir="$out/fig10/lumpy"
# Fig. 6: Ideal2D_E versus the number of images, against Ideal2D_T (white noise, a′ = 0.05).
timed fig6_ideal2d_e python -m torchstereo experiment=ideal2d_convergence "${common[@]}" \
    hydra.run.dir="$out/fig6/ideal2d_e"
timed ideal2d_t python -m torchstereo observer=ideal2d_t "${common[@]}" \
    hydra.run.dir="$out/fig6/ideal2d_t"
# Fig. 8: Stereo_2D(β = 0) against Ideal2D_T.
timed fig8_stereo_2d python -m torchstereo experiment=stereo_2d_validation "${common[@]}" \
    hydra.run.dir="$out/fig8/stereo_2d"
python -m torchstereo.report "$out"
