#!/usr/bin/env bash
# The paper's comparison on SynthMAD/SynthHAF with its full protocol: leave-one-subject-out over the five
# subjects, every method fitted and tested five times, results averaged over the rounds (`manipred crossval`).
# Run from the repository root: bash benchmarks/paper_study_loso.sh [OUT]
# Writes OUT/<method>/ (OUT default runs/loso; per fold and aggregate metrics.json, report.md, plots/), the
# side-by-side tables benchmarks/paper_study_loso_{mad,haf}.md, the paper's claims with paired intervals
# (benchmarks/paper_study_loso_findings.md, benchmarks/paper_findings.py), the figure docs/paper_study_acc_over_time.png,
# and the wall times in benchmarks/paper_study_loso.times; with another OUT the tables, figure, log and times
# go into OUT instead, so that a variant never overwrites the shipped ones.
# DECISION='{name: stable, k: 5, threshold: 0.5}' gives every crossval that decision rule (--decision): nothing
# to tune, so no inner tuning models, which is what the study computed before decision tuning.
# SEEDS=N trains every method with N seeds (crossval --seeds N: seeds 0..N-1 in one plan); the reports then
# compare the methods over the (fold, seed) units with intervals. V+F's force stage is seed 0's force LSTM.
# Resumable: rerunning skips finished folds (and the feature cache is reused).
set -euo pipefail
export MANIPRED_WANDB=${MANIPRED_WANDB:-0}
out=${1:-runs/loso}
if [[ $out == runs/loso ]]; then docs=benchmarks/paper_study_loso fig=docs/paper_study_acc_over_time.png
else mkdir -p "$out"; docs=$out/paper_study_loso fig=$out/paper_study_acc_over_time.png; fi
log=$docs.log
times=$docs.times
: > "$log"; : > "$times"
rule=()
[[ -n ${DECISION:-} ]] && rule=(--decision "$DECISION")
stage=folds/subject_s05
if [[ -n ${SEEDS:-} && ${SEEDS} != 1 ]]; then rule+=(--seeds "$SEEDS"); stage=folds/subject_s05/seeds/seed_0; fi
source "$(dirname "$0")/study_step.sh"  # step NAME ARGS...: run manipred ARGS, time it
step extract_mad_hog extract --config configs/mad_hog_lstm.yaml
step extract_haf_hog extract --config configs/haf_force_lstm.yaml
step svm_hog crossval --config configs/baselines/svm_hog.yaml --out "$out/svm_hog" "${rule[@]}"
step hmm_hog crossval --config configs/baselines/hmm_hog.yaml --out "$out/hmm_hog" "${rule[@]}"
step lstm_hog crossval --config configs/mad_hog_lstm.yaml --out "$out/lstm_hog" "${rule[@]}"
# LSTM-CNN: EfficientNet-Lite0 (shipped ImageNet weights; precision auto: bf16 where the CPU or GPU computes it natively, else fp32), the offline stand-in for the paper's VGG16
step extract_mad_effnet extract --config configs/mad_effnet_lstm.yaml
step lstm_effnet crossval --config configs/mad_effnet_lstm.yaml --out "$out/lstm_effnet" "${rule[@]}"
step force_lstm crossval --config configs/haf_force_lstm.yaml --out "$out/force_lstm" "${rule[@]}"
# V+F: the force model is the HAF force LSTM trained on HAF subjects s01-s04 (its s05 fold above); it
# is the frozen force stage of every MAD round's V+F model (its forces are appended to the HOG features).
step vf_hog crossval --config configs/mad_vf.yaml --out "$out/vf_hog" "${rule[@]}" \
  --model.init_args.force_stage '{config: configs/haf_force_lstm.yaml, ckpt: '"$out"'/force_lstm/'"$stage"'/model.ckpt}'
step joint_vf crossval --config configs/joint_vf.yaml --out "$out/joint_vf" "${rule[@]}"
manipred report SVM="$out"/svm_hog HMM="$out"/hmm_hog LSTM-HOG="$out"/lstm_hog \
  LSTM-EffNet="$out"/lstm_effnet V+F="$out"/vf_hog \
  --out "${docs}_mad.md" --plot "$fig" >> "$log" 2>&1
manipred report force-LSTM="$out"/force_lstm joint-V+F="$out"/joint_vf \
  --out "${docs}_haf.md" >> "$log" 2>&1
how="${SEEDS:+SEEDS=$SEEDS }${DECISION:+DECISION='$DECISION' }bash benchmarks/paper_study_loso.sh $*"
stamp "${docs}_mad.md" "The paper's study on SynthMAD: actions, leave-one-subject-out" "$how"
stamp "${docs}_haf.md" "The paper's study on SynthHAF: forces, leave-one-subject-out" "$how"
python benchmarks/paper_findings.py "$out" > "${docs}_findings.md.tmp" && mv "${docs}_findings.md.tmp" "${docs}_findings.md"
stamp "${docs}_findings.md" "The paper's claims on SynthMAD/SynthHAF: paired differences with 95 % intervals" "$how"
python benchmarks/summarise_study.py --folds SVM="$out"/svm_hog HMM="$out"/hmm_hog LSTM-HOG="$out"/lstm_hog \
  LSTM-EffNet="$out"/lstm_effnet V+F="$out"/vf_hog | tee -a "$log"
python benchmarks/summarise_study.py --force --folds force-LSTM="$out"/force_lstm joint-V+F="$out"/joint_vf | tee -a "$log"
