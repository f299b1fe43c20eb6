#!/usr/bin/env bash
# benchmarks/early_decisions.md: manipred lstm/gru/tcn on four UCR/UEA sets (the .ts files bundled in the aeon
# wheel), each fit tuning the default decision rule on out-of-fold predictions of 3 inner models of the training
# split. Usage: bash benchmarks/early_decisions.sh TS_DIR OUT_DIR [NAME ...]   (TS_DIR/NAME/NAME_{TRAIN,TEST}.ts)
# Then: python benchmarks/early_decisions.py OUT_DIR  (every rule, tuned on the saved out-of-fold predictions).
# MODELS="tcn gru" restricts the encoders (default: lstm gru tcn; minirocket: the causal MiniRocket at its
# defaults); a finished run is never redone. OBJECTIVE=prefix_weighted trains the action head with the
# earliness-aware loss (heads.action.objective; default: the plain per-frame loss).
# NAMEpN (e.g. ACSF1p10): NAME converted with `ts_to_manipred.py --pool N` (frames = blocks of N steps, 8 statistics
# each); STATS=mean,std,min,max gives the earlier converter's 4 (passed as --stats).
# SEED=N: the run's seed (seed_everything; default 0); give each seed its own OUT_DIR.
# LR=V (Adam's learning rate, default 0.001) and CLIP=V (trainer.gradient_clip_val, default 1.0; the inner tuning
# models clip alike): LR=0.003 CLIP=null is the setting before 2026-12-16, whose tcn stalled on some seeds.
# INNER=steps: the 3 inner tuning models train ceil(epochs·3/2) epochs (tuning.max_epochs), as many training
# examples (optimizer steps, batch 10) as the final model sees on the whole training split; default: same epochs.
# K_INNER=N: N inner tuning models instead of 3 (tuning.k_inner; each trains on (N-1)/N of the training split).
# Epochs (since 2026-12-21): 3x each set's count used at lr 0.003 before 2026-12-21 (60 / 100 / 40 / 150 for
# ItalyPowerDemand / ArrowHead / OSULeaf / ACSF1p10), so that lr x optimizer steps is what those counts were
# chosen for; at lr 0.001 the old counts left the models under-trained on short prefixes (early_decisions.md,
# "Epochs at lr 0.001"). ACSF1 (raw length, not in the tables since) keeps 30.
# Another data set: EPOCHS=N is required (one count for every NAME given; it also overrides the table above);
# the tcn's depth is the smallest whose receptive field covers the longest training series (at most 9, the
# rule behind the table), or LEVELS=N.
set -euo pipefail
TS=${1:?TS_DIR}; OUT=${2:?OUT_DIR}; shift 2
NAMES=${*:-ItalyPowerDemand ArrowHead OSULeaf ACSF1}
PY=${PY:-python}
export MANIPRED_WANDB=0
declare -A EPOCHS_OF=([ItalyPowerDemand]=180 [ArrowHead]=300 [OSULeaf]=120 [ACSF1]=30 [ACSF1p10]=450)
declare -A LEVELS_OF=([ItalyPowerDemand]=4 [ArrowHead]=7 [OSULeaf]=8 [ACSF1]=9 [ACSF1p10]=7)
for n in $NAMES; do  # every name needs an epoch count before anything runs
  [ -n "${EPOCHS:-}${EPOCHS_OF[$n]:-}" ] || { echo "early_decisions.sh: no epoch count for $n (this script has" \
    "${!EPOCHS_OF[*]}); give one with EPOCHS=N: the sets here train 1200-4500 optimizer steps of batch 10, and" \
    "'python benchmarks/early_decisions_probe.py curve RUN' shows whether a run ended under-fitted" >&2; exit 2; }
done
levels_for() {  # smallest TCN depth (kernel 3: 2^(L+1)-1 frames) covering the longest training series, at most 9
  local t l=1
  t=$(awk -F, 'NR == 1 {for (i = 1; i <= NF; i++) c[$i] = i; next}
               $c["split"] == "train" && $c["n_frames"] + 0 > m {m = $c["n_frames"] + 0} END {print m + 0}' "$1")
  while [ $(( (1 << (l + 1)) - 1 )) -lt "$t" ] && [ $l -lt 9 ]; do l=$((l + 1)); done
  echo $l
}
for n in $NAMES; do
  base=$n; pool=()
  if [[ $n =~ ^(.+)p([0-9]+)$ ]]; then base=${BASH_REMATCH[1]}; pool=(--pool "${BASH_REMATCH[2]}" ${STATS:+--stats "$STATS"}); fi
  [ -f "$OUT/data/$n/manifest.csv" ] || $PY benchmarks/ts_to_manipred.py "$TS/$base/${base}_TRAIN.ts" "$TS/$base/${base}_TEST.ts" "$OUT/data/$n" "${pool[@]}"
  epochs=${EPOCHS:-${EPOCHS_OF[$n]}}
  levels=${LEVELS:-${LEVELS_OF[$n]:-$(levels_for "$OUT/data/$n/manifest.csv")}}
  for m in ${MODELS:-lstm gru tcn}; do
    run="$OUT/runs/$n/$m"
    [ -f "$run/metrics.json" ] && { echo "$n $m: done before"; continue; }
    if [ $m = tcn ]; then enc="{name: tcn, proj: 32, hidden: 64, levels: $levels}"
    elif [ $m = minirocket ]; then enc="{name: minirocket}"
    else enc="{name: $m, proj: 32, hidden: 64}"; fi
    mkdir -p "$run"
    cat > "$run.yaml" <<YAML
seed_everything: ${SEED:-0}
trainer: {max_epochs: $epochs, default_root_dir: $run, accelerator: cpu, gradient_clip_val: ${CLIP:-1.0}}
data: {dataset: {name: manifest, root: $OUT/data/$n}, split: predefined, cache_dir: $OUT/cache, batch_size: 10}
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: $enc
    heads: {action: {name: action, objective: ${OBJECTIVE:-frame}}}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: ${LR:-0.001}}}
YAML
    tuning=()
    if [ "${INNER:-}" = steps ]; then tuning+=("max_epochs: $(( (epochs * 3 + 1) / 2 ))"); fi
    if [ -n "${K_INNER:-}" ]; then tuning+=("k_inner: $K_INNER"); fi
    if [ ${#tuning[@]} -gt 0 ]; then t=$(printf ', %s' "${tuning[@]}"); echo "tuning: {${t:2}}" >> "$run.yaml"; fi

    start=$(date +%s)
    $PY -m manipred.apps.cli fit --config "$run.yaml" > "$run.log" 2>&1
    echo "$n $m: $(( $(date +%s) - start )) s  $(tail -1 "$run.log")" | tee -a "$OUT/times.txt"
  done
done
