# The paper's model on SynthMAD: VGG16 fc7 (4096-d) -> linear projection 64 -> LSTM 64 -> per-frame softmax.
# Needs ImageNet VGG16 weights: put vgg16-397923af.pth in $TORCH_HOME/hub/checkpoints/ (default
# ~/.cache/torch/hub/checkpoints/) or set data.backbone.weights_path; without them the run stops with that message.
seed_everything: 0
trainer:
  max_epochs: 100          # the paper: "training stops after 100 epochs"
  default_root_dir: runs/mad_vgg16_lstm
  accelerator: auto
data:
  dataset: {name: synth, preset: mad, root: data/synth-mad}
  tracker: camshift
  backbone: {name: vgg16, precision: auto}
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
