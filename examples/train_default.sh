#!/usr/bin/env bash
# How small-synth (depthcli/checkpoints/depthmt-small-synth.pt, the first default; the default
# today, small-wise, descends from it: small-synth -> small-synth-fill -> small-synth-transfer ->
# small-scanfit -> small-snap -> small-wise, each step in its model card under docs/) was made: synthetic
# training data, a held-out test set from other seeds, training with the paper's recipe (SG + DG
# end to end, D_S and D_R, all four losses) with this project's changes (eq. 1 at the scan's
# returns, discriminators from step 1500 at weight 1, cosine lr, augmentation, DG also on LiDAR
# input), then the evaluation tables of the README.
# Usage: bash examples/train_default.sh WORK_DIR   (CPU, 2 cores: about 20 min of data, 1.6 h of training, 5 min of evaluation)
set -euo pipefail
work=${1:?usage: train_default.sh WORK_DIR}
export OMP_WAIT_POLICY=PASSIVE
train=$work/synth_train test=$work/synth_test

depthmt synth "$train" --scenes 24 --frames 25 --seed 1000 --no-preview -q
depthmt synth "$test" --scenes 4 --frames 22 --seed 90000 --no-preview -q

# examples/train_default.json holds the training options: L1 + smoothness for steps 0-1499, then
# the two discriminators join (weight 1); cosine lr decay; 2100 steps
here=$(cd "$(dirname "$0")" && pwd)
roots=(--kitti-root "$train/kitti" --kitti-raw-root "$train/kitti_raw" --vkitti-root "$train/vkitti")
depthmt train --config "$here/train_default.json" "${roots[@]}" --config-preset small --out "$work/runs/default2"
# then 1200 more steps: the same options with --steps 3300 --resume auto (exact continuation;
# the cosine schedule now spans 3300 steps, so the lr restarts at its step-2100 value, 1.5e-4)
depthmt train --config "$here/train_default.json" "${roots[@]}" --config-preset small --out "$work/runs/default2" \
  --steps 3300 --resume auto

# Eigen-format list of every held-out KITTI-style frame (velodyne ground truth)
for drive in "$test"/kitti_raw/2000_01_01/*_sync; do
  for bin in "$drive"/velodyne_points/data/*.bin; do
    echo "2000_01_01/$(basename "$drive") $(basename "$bin" .bin) l"
  done
done > "$work/test_split.txt"

# the README's tables: the model and the baselines, same code, same frames
final=$work/runs/default2/final.pt
depthmt eval estimate --weights "$final" --kitti-raw-root "$test/kitti_raw" --split-file "$work/test_split.txt" --crop garg --device cpu
depthmt eval estimate --baseline mean --mean-depth 16.95 --kitti-raw-root "$test/kitti_raw" --split-file "$work/test_split.txt" --crop garg
depthmt eval estimate --weights "$final" --gt-source annotated --kitti-root "$test/kitti" --kitti-raw-root "$test/kitti_raw" \
  --split-file "$work/test_split.txt" --crop garg --device cpu
depthmt eval estimate --baseline mean --mean-depth 16.95 --gt-source annotated --kitti-root "$test/kitti" \
  --kitti-raw-root "$test/kitti_raw" --split-file "$work/test_split.txt" --crop garg
depthmt eval complete --weights "$final" --kitti-root "$test/kitti" --device cpu
depthmt eval complete --baseline nearest --kitti-root "$test/kitti"
depthmt eval complete --baseline linear --kitti-root "$test/kitti"
