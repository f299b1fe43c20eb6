#!/usr/bin/env bash
# The paper's comparison on SynthMAD/SynthHAF, held-out subject s05 (fold -1 of leave-one-subject-out).
# Run from the repository root: bash benchmarks/paper_study.sh   (writes benchmarks/paper_study.md)
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
log=benchmarks/paper_study.log
: > "$log"
run() {  # name, args...
  local name=$1; shift
  local t0=$(date +%s)
  manipred "$@" >> "$log" 2>&1
  echo "$name $(( $(date +%s) - t0 ))" >> benchmarks/paper_study.times
}
: > benchmarks/paper_study.times
run lstm_hog fit --config configs/mad_hog_lstm.yaml
run hmm_hog fit --config configs/baselines/hmm_hog.yaml
run svm_hog fit --config configs/baselines/svm_hog.yaml
run force_lstm fit --config configs/haf_force_lstm.yaml
run vf_hog fit --config configs/mad_vf.yaml
run joint_vf fit --config configs/joint_vf.yaml
manipred report SVM=runs/svm_hog HMM=runs/hmm_hog LSTM-HOG=runs/mad_hog_lstm V+F=runs/mad_vf \
  --out benchmarks/paper_study_mad.md >> "$log" 2>&1
manipred report force-LSTM=runs/haf_force_lstm joint-V+F=runs/joint_vf --out benchmarks/paper_study_haf.md >> "$log" 2>&1
