# The causal MiniRocket encoder on HOG features (1764-d), SynthMAD; the same data and rule as mad_hog_lstm.yaml.
# The kernels and biases are fixed (biases from the training split), only the per-frame head trains.
seed_everything: 0
trainer:
  max_epochs: 40
  default_root_dir: runs/mad_hog_minirocket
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
    encoder: {name: minirocket, dilations: 8, biases: 4}
    heads: {action: {name: action}}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.001}}
