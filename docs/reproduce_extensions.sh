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
designs=channels=sscho,mscho_a,mscho_b,mscho_c,vcho
timed platisa_exact python -m torchstereo -m experiment=platisa_cho "$designs" background=white \
    display=identity estimator=theoretical signal.amplitude=0.07 "${common[@]}" \
    hydra.sweep.dir="$out/platisa/designs/white_exact"
timed platisa_white python -m torchstereo -m experiment=platisa_cho "$designs" background=white \
    display=identity signal.amplitude=0.07 "${common[@]}" hydra.sweep.dir="$out/platisa/designs/white"
timed platisa_lumpy python -m torchstereo -m experiment=platisa_cho "$designs" "${common[@]}" \
    hydra.sweep.dir="$out/platisa/designs/lumpy"
timed platisa_training python -m torchstereo -m experiment=platisa_cho channels=mscho_a,mscho_b \
    channels.n_train=200,500,1000,3000 "${common[@]}" hydra.sweep.dir="$out/platisa/training"
# User volumes: 6,000 clustered lumpy volumes stored in HDF5 stand in for a user's data set; the
# same background generated on the fly (signal scaled by the file's standard deviation, as
# standardize=true does) must give the same SNRs within their intervals.
uv="$out/user_volumes"
if [ ! -f "$uv/volumes.h5" ]; then
    timed user_volumes_write python -m torchstereo.volumes "$uv/volumes.h5" \
        --background clustered_lumpy --n 6000
fi
timed user_volumes python -m torchstereo experiment=user_volumes background.path="$uv/volumes.h5" \
    '+sweep.beta=[0,10,20,30]' "${common[@]}" hydra.run.dir="$uv/file"
std=$(python -c "from torchstereo.volumes import FileVolumes as F; print(F(path='$uv/volumes.h5').std_value())")
timed user_volumes_generated python -m torchstereo experiment=user_volumes \
    background=clustered_lumpy '~background.standardize' signal.amplitude="$std" \
    '+sweep.beta=[0,10,20,30]' \
    "${common[@]}" hydra.run.dir="$uv/generated"
python -m torchstereo.report "$uv"
python -m torchstereo.report "$out/platisa/designs"
python -m torchstereo.report "$out/platisa/training"
python -m torchstereo.report "$out"
