# The embedded default: a small procedural synthetic dataset (generated once into data/), hand tracked with
# CamShift, HOG features (cached in .cache/), the paper's model (linear projection -> 1-layer LSTM 64 ->
# per-frame softmax, loss at every frame), trained on every subject but the last and tested on it.
seed_everything: 0
trainer:
  max_epochs: 40
  default_root_dir: runs/quickstart
  accelerator: cpu
data:
  dataset: {name: synth, preset: quickstart, root: data/synth-quickstart}
  tracker: camshift
  backbone: hog
  crop: {scale: 2.0}   # the patch: 2x the tracked box (chosen by LOSO over s01-s03, docs/TRACKING.md)
  split: loso
  fold: -1            # test on the last subject, train on the others
  label_space: object
  batch_size: 10      # the paper's mini-batch size
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 64, hidden: 64}
    heads:
      action: {name: action}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.003}
