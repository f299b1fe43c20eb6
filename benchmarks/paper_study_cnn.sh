#!/usr/bin/env bash
# The CNN column of the paper study, on a subset for time: objects cup and spoon of SynthMAD (250 clips), LSTM on
# EfficientNet-Lite0 features (bf16, shipped ImageNet weights) vs LSTM on HOG, same held-out subject (s05).
# Run from the repository root after benchmarks/paper_study.sh (it reuses the HOG feature cache).
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
log=benchmarks/paper_study.log
sub=(--data.objects '[cup, spoon]')
t0=$(date +%s); manipred fit --config configs/mad_effnet_lstm.yaml "${sub[@]}" --data.num_workers 1 \
  --trainer.default_root_dir runs/cnn_subset/effnet >> "$log" 2>&1
echo "lstm_effnet_cup_spoon $(( $(date +%s) - t0 ))" >> benchmarks/paper_study.times
t0=$(date +%s); manipred fit --config configs/mad_hog_lstm.yaml "${sub[@]}" --trainer.default_root_dir runs/cnn_subset/hog >> "$log" 2>&1
echo "lstm_hog_cup_spoon $(( $(date +%s) - t0 ))" >> benchmarks/paper_study.times
manipred report LSTM-HOG=runs/cnn_subset/hog LSTM-EffNet=runs/cnn_subset/effnet --out benchmarks/paper_study_cnn.md >> "$log" 2>&1
