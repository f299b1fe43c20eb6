# The paper's LSTM on EfficientNet-Lite0 features (ImageNet weights shipped in a PyPI package; the offline stand-in for VGG16), on SynthMAD (625 clips, generated once).
seed_everything: 0
trainer:
  max_epochs: 100          # the paper: "training stops after 100 epochs"
  default_root_dir: runs/mad_effnet_lstm
  accelerator: auto
data:
  dataset: {name: synth, preset: mad, root: data/synth-mad}
  tracker: camshift
  backbone: {name: efficientnet_lite0, precision: auto}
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
