# benchmarks/early_decisions.md, SynthMAD part (reduced for a 2-core machine: cup + spoon, 3 reps, 20 epochs).
# Data: manipred synth --preset mad --out /work/bench_i15/synth-mad-cs --set '{objects: [cup, spoon], reps: 3}'
# Run:  manipred crossval --config benchmarks/early_decisions_synthmad.yaml   (leave-one-subject-out, 5 folds)
seed_everything: 0
trainer:
  max_epochs: 20
  default_root_dir: /work/bench_i15/synthmad
  accelerator: cpu
data:
  dataset: {name: manifest, root: /work/bench_i15/synth-mad-cs}
  tracker: camshift
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  label_space: object
  batch_size: 10
  cache_dir: /work/bench_i15/cache
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 64, hidden: 64}
    heads: {action: {name: action}}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.003}}
