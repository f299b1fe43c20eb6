# Force estimation (the paper's Sec. "RNN for prediction of forces"): LSTM 128 regresses the 4 finger-tip
# forces (normalised to [0,1]) from HOG features of the tracked hand, on SynthHAF (glove volts -> newtons).
seed_everything: 0
trainer:
  max_epochs: 100
  default_root_dir: runs/haf_force_lstm
  accelerator: auto
data:
  dataset: {name: synth, preset: haf, root: data/synth-haf}
  tracker: camshift
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  fold: -1
  force_norm: dataset      # divide by each finger's max over the training subjects
  batch_size: 10
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 64, hidden: 128}
    heads: {force: {name: force}}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.001}}
