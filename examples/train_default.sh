#!/usr/bin/env bash
# How the shipped default weights (depthcli/checkpoints/depthmt-small-synth.pt) were made:
# synthetic training data, a held-out test set from other seeds, training with the paper's
# recipe (+ augmentation and DG on LiDAR input), then the evaluation table of the README.
# Usage: bash examples/train_default.sh WORK_DIR   (CPU, 2 cores: about 20 min of data, 1 h of training)
set -euo pipefail
work=${1:?usage: train_default.sh WORK_DIR}
export OMP_WAIT_POLICY=PASSIVE
train=$work/synth_train test=$work/synth_test

depthmt synth "$train" --scenes 24 --frames 25 --seed 1000 --no-preview -q
depthmt synth "$test" --scenes 4 --frames 22 --seed 90000 --no-preview -q

depthmt train --data kitti,vkitti --kitti-root "$train/kitti" --kitti-raw-root "$train/kitti_raw" \
  --vkitti-root "$train/vkitti" --config-preset small --crop 192x448 -b 4 --steps 1600 --lr 5e-4 \
  --val-every 350 --ckpt-every 100 --log-every 10 --workers 1 --device cpu \
  --augment --dg-sparse-weight 100 --seed 0 --out "$work/runs/default"

# Eigen-format list of every held-out KITTI-style frame (velodyne ground truth)
for drive in "$test"/kitti_raw/2000_01_01/*_sync; do
  for bin in "$drive"/velodyne_points/data/*.bin; do
    echo "2000_01_01/$(basename "$drive") $(basename "$bin" .bin) l"
  done
done > "$work/test_split.txt"
