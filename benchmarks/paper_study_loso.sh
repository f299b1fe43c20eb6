#!/usr/bin/env bash
# The paper's comparison on SynthMAD/SynthHAF with its full protocol: leave-one-subject-out over the five
# subjects, every method fitted and tested five times, results averaged over the rounds (`manipred crossval`).
# Run from the repository root: bash benchmarks/paper_study_loso.sh
# Writes runs/loso/<method>/ (per fold and aggregate metrics.json, report.md, plots/), the side-by-side tables
# benchmarks/paper_study_loso_{mad,haf}.md, the figure docs/paper_study_acc_over_time.png, and the wall times in benchmarks/paper_study_loso.times.
# Resumable: rerunning skips finished folds (and the feature cache is reused).
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
log=benchmarks/paper_study_loso.log
times=benchmarks/paper_study_loso.times
: > "$log"; : > "$times"
source "$(dirname "$0")/study_step.sh"  # step NAME ARGS...: run manipred ARGS, time it
step extract_mad_hog extract --config configs/mad_hog_lstm.yaml
step extract_haf_hog extract --config configs/haf_force_lstm.yaml
step svm_hog crossval --config configs/baselines/svm_hog.yaml --out runs/loso/svm_hog
step hmm_hog crossval --config configs/baselines/hmm_hog.yaml --out runs/loso/hmm_hog
step lstm_hog crossval --config configs/mad_hog_lstm.yaml --out runs/loso/lstm_hog
# LSTM-CNN: EfficientNet-Lite0 (shipped ImageNet weights; precision auto: bf16 where the CPU or GPU computes it natively, else fp32), the offline stand-in for the paper's VGG16
step extract_mad_effnet extract --config configs/mad_effnet_lstm.yaml
step lstm_effnet crossval --config configs/mad_effnet_lstm.yaml --out runs/loso/lstm_effnet
step force_lstm crossval --config configs/haf_force_lstm.yaml --out runs/loso/force_lstm
# V+F: the force model is the HAF force LSTM trained on HAF subjects s01-s04 (its s05 fold above); it
# is the frozen force stage of every MAD round's V+F model (its forces are appended to the HOG features).
step vf_hog crossval --config configs/mad_vf.yaml --out runs/loso/vf_hog \
  --model.init_args.force_stage '{config: configs/haf_force_lstm.yaml, ckpt: runs/loso/force_lstm/folds/subject_s05/model.ckpt}'
step joint_vf crossval --config configs/joint_vf.yaml --out runs/loso/joint_vf
manipred report SVM=runs/loso/svm_hog HMM=runs/loso/hmm_hog LSTM-HOG=runs/loso/lstm_hog \
  LSTM-EffNet=runs/loso/lstm_effnet V+F=runs/loso/vf_hog \
  --out benchmarks/paper_study_loso_mad.md --plot docs/paper_study_acc_over_time.png >> "$log" 2>&1
manipred report force-LSTM=runs/loso/force_lstm joint-V+F=runs/loso/joint_vf \
  --out benchmarks/paper_study_loso_haf.md >> "$log" 2>&1
python benchmarks/summarise_study.py --folds SVM=runs/loso/svm_hog HMM=runs/loso/hmm_hog LSTM-HOG=runs/loso/lstm_hog \
  LSTM-EffNet=runs/loso/lstm_effnet V+F=runs/loso/vf_hog | tee -a "$log"
python benchmarks/summarise_study.py --force --folds force-LSTM=runs/loso/force_lstm joint-V+F=runs/loso/joint_vf | tee -a "$log"
