# V+F, the paper's two-stage model: the force LSTM trained on SynthHAF (configs/haf_force_lstm.yaml) predicts
# forces for SynthMAD; they are appended to the HOG features for action prediction. One command trains both:
# the force model (model.init_args.force_stage) is fitted first if runs/haf_force_lstm/model.ckpt does not exist yet.
seed_everything: 0
trainer:
  max_epochs: 100
  default_root_dir: runs/mad_vf
  accelerator: auto
data:
  dataset: {name: synth, preset: mad, root: data/synth-mad}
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
    encoder: {name: lstm, proj: 64, hidden: 64}
    heads: {action: {name: action}}
    # stage 1, frozen inside this model: its clamped forces are appended to the HOG features
    force_stage: {config: configs/haf_force_lstm.yaml, ckpt: runs/haf_force_lstm/model.ckpt}
    optimizer: {class_path: torch.optim.Adam, init_args: {lr: 0.001}}
