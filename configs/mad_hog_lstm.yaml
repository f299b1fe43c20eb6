# The paper's LSTM on HOG features (its "LSTM HOG" column), on SynthMAD (625 clips, generated once).
seed_everything: 0
trainer:
  max_epochs: 100          # the paper: "training stops after 100 epochs"
  default_root_dir: runs/mad_hog_lstm
  accelerator: auto
data:
  dataset: {name: synth, preset: mad, root: data/synth-mad}
  tracker: camshift
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  fold: -1
  label_space: object      # 5-way per object, as the paper
  batch_size: 10
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 64, hidden: 64}
    heads: {action: {name: action}}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.001}}
