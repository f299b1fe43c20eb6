# The paper's SVM baseline on effnet features of SynthMAD: PCA to 128 dimensions (fit on the training fold
# only), SVM on sliding windows of 36 frames combined by majority vote. Fitted once at the end of the single
# training epoch (no optimiser); same splits, outputs and evaluator as the LSTM configs.
seed_everything: 0
trainer:
  max_epochs: 1
  default_root_dir: runs/svm_effnet
  accelerator: cpu
data:
  dataset: {name: synth, preset: mad, root: data/synth-mad}
  tracker: camshift
  backbone: {name: efficientnet_lite0, precision: auto}
  crop: {scale: 1.6}
  split: loso
  fold: -1
  label_space: object
  batch_size: 10
model:
  class_path: manipred.models.baselines.module.BaselineModule
  init_args:
    baseline: {name: svm}
