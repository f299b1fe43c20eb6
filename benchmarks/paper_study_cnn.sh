#!/usr/bin/env bash
# The CNN column of the paper study: EfficientNet-Lite0 (bf16, shipped ImageNet weights) features of SynthMAD,
# LSTM on them, same held-out subject as benchmarks/paper_study.sh. Run from the repository root.
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
log=benchmarks/paper_study.log
t0=$(date +%s); manipred extract --config configs/mad_effnet_lstm.yaml --data.num_workers 1 >> "$log" 2>&1
echo "extract_effnet $(( $(date +%s) - t0 ))" >> benchmarks/paper_study.times
t0=$(date +%s); manipred fit --config configs/mad_effnet_lstm.yaml >> "$log" 2>&1
echo "lstm_effnet $(( $(date +%s) - t0 ))" >> benchmarks/paper_study.times
manipred report SVM=runs/svm_hog HMM=runs/hmm_hog LSTM-HOG=runs/mad_hog_lstm LSTM-EffNet=runs/mad_effnet_lstm \
  V+F=runs/mad_vf --out benchmarks/paper_study_mad.md >> "$log" 2>&1
