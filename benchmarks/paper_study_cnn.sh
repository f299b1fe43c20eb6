#!/usr/bin/env bash
# The CNN column of the paper study, on a subset for time: objects cup and spoon of SynthMAD (250 clips), LSTM on
# EfficientNet-Lite0 features (precision auto, shipped ImageNet weights) vs LSTM on HOG, leave-one-subject-out (5 rounds).
# Run from the repository root: bash benchmarks/paper_study_cnn.sh   (reuses data/synth-mad and the HOG cache
# of benchmarks/paper_study_loso.sh when they exist; writes benchmarks/paper_study_cnn.md, times appended to
# benchmarks/paper_study_loso.times)
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
log=benchmarks/paper_study_cnn.log
times=benchmarks/paper_study_loso.times
: > "$log"
sub=(--data.objects '[cup, spoon]')
source "$(dirname "$0")/study_step.sh"  # step NAME ARGS...: run manipred ARGS, time it
step extract_cup_spoon_effnet extract --config configs/mad_effnet_lstm.yaml "${sub[@]}"
step lstm_effnet_cup_spoon crossval --config configs/mad_effnet_lstm.yaml "${sub[@]}" --out runs/loso_cnn/effnet
step lstm_hog_cup_spoon crossval --config configs/mad_hog_lstm.yaml "${sub[@]}" --out runs/loso_cnn/hog
manipred report LSTM-HOG=runs/loso_cnn/hog LSTM-EffNet=runs/loso_cnn/effnet --out benchmarks/paper_study_cnn.md >> "$log" 2>&1
stamp benchmarks/paper_study_cnn.md "LSTM on EfficientNet-Lite0 against LSTM on HOG, SynthMAD cup + spoon" "bash benchmarks/paper_study_cnn.sh"
