#!/usr/bin/env bash
# How small-synth-transfer (depthcli/checkpoints/depthmt-small-synth-transfer.pt, a previous default;
# small-snap keeps its SG bit for bit; the default today, small-wise, averages it with fine-tunings) was made: SG of
# small-synth-fill fine-tuned for real photos (DG frozen, so completion is unchanged) on the
# residential / vegetated synthetic scenes, full-height crops, Fourier style transfer and photo
# detail from unlabelled real photos. See docs/model-card-small-synth-transfer.md.
# Usage: bash examples/train_transfer.sh WORK_DIR PHOTOS REALVAL_SETS
#   PHOTOS: a folder of real driving photos (no depth); REALVAL_SETS: ../shared/realval/build.py's output
#   (validation and checkpoint selection only, never trained on). 2-core CPU: ~25 min of data, ~60 min of training.
set -euo pipefail
work=${1:?usage: train_transfer.sh WORK_DIR PHOTOS REALVAL_SETS} photos=${2:?} sets=${3:?}
export OMP_WAIT_POLICY=PASSIVE
here=$(cd "$(dirname "$0")" && pwd)
depthmt synth "$work/synR" --scenes 48 --frames 10 --layout kitti --seed 50000 --no-preview -q
depthmt synth "$work/synR2" --scenes 48 --frames 10 --layout kitti --seed 60000 --no-preview -q
real_val=(--real-val "$sets/estimation/split.txt" --select-by real_abs_rel)

# phase 1: 800 steps on the first 48 scenes (examples/train_transfer.json)
depthmt train --config "$here/train_transfer.json" --style-photos "$photos" "${real_val[@]}" \
  --kitti-root "$work/synR/kitti" --kitti-raw-root "$work/synR/kitti_raw" --out "$work/runs/transfer1"

# phase 2: 1000 more steps from phase 1 on all 96 scenes (drives of the second set renumbered +100)
merged=$work/synRR
for src in "$work/synR" "$work/synR2"; do
  offset=0; [ "$src" = "$work/synR2" ] && offset=100
  for d in $(cd "$src" && find kitti_raw kitti -type d -name "2000_01_01_drive_*_sync" -prune); do
    number=$(basename "$d"); number=${number#2000_01_01_drive_}; number=${number%_sync}
    mkdir -p "$merged/$(dirname "$d")"
    ln -sfn "$src/$d" "$merged/$(dirname "$d")/$(printf "2000_01_01_drive_%04d_sync" $((10#$number + offset)))"
  done
done
ln -sf "$work"/synR/kitti_raw/2000_01_01/calib_*.txt "$merged/kitti_raw/2000_01_01/"
depthmt train --config "$here/train_transfer.json" --style-photos "$photos" "${real_val[@]}" \
  --kitti-root "$merged/kitti" --kitti-raw-root "$merged/kitti_raw" --out "$work/runs/transfer2" \
  --weights "$work/runs/transfer1/final.pt" --steps 1000 --lr 1e-4 --seed 1
