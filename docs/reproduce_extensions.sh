#!/usr/bin/env bash
# Regenerates the "Beyond the paper" section of docs/RESULTS.md.
# Usage: bash docs/reproduce_extensions.sh [OUT]   (default OUT=outputs/extensions)
set -euo pipefail
out=${1:-outputs/extensions}
mkdir -p "$out"
timed() {
    local name=$1; shift
    local start=$SECONDS
    "$@"
    echo "$name $((SECONDS - start))" | tee -a "$out/wall_times.txt"
}
common=(progress=false)  # finished runs in OUT are read back, not recomputed

timed crosstalk python -m torchstereo -m experiment=display_crosstalk "${common[@]}" \
    hydra.sweep.dir="$out/crosstalk"
timed bit_depth python -m torchstereo -m experiment=display_bit_depth "${common[@]}" \
    hydra.sweep.dir="$out/bit_depth"
timed stereo_cho python -m torchstereo -m experiment=stereo_cho render.beta=0,10,20,30 \
    "${common[@]}" hydra.sweep.dir="$out/stereo_cho"
timed anthropomorphic python -m torchstereo -m experiment=anthropomorphic render.beta=0,6,8,10 \
    "${common[@]}" hydra.sweep.dir="$out/anthropomorphic"
timed multiview python -m torchstereo experiment=multiview "${common[@]}" \
    hydra.run.dir="$out/multiview"
timed perspective python -m torchstereo -m experiment=perspective render.projection=orthographic,perspective \
    "${common[@]}" hydra.sweep.dir="$out/perspective"
python -m torchstereo.report "$out"
