# The joint variant the paper proposes as future work: one model trained on vision with both heads where
# forces are available (SynthHAF): per-frame action softmax + force regression, losses weighted here.
seed_everything: 0
trainer:
  max_epochs: 100
  default_root_dir: runs/joint_vf
  accelerator: auto
data:
  dataset: {name: synth, preset: haf, root: data/synth-haf}
  tracker: camshift
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  fold: -1
  label_space: object
  batch_size: 10
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 64, hidden: 128}
    heads:
      action: {name: action, weight: 1.0}
      force: {name: force, weight: 5.0}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.001}}
