# Your own clips (README "Your own videos"): a dataset made by `manipred import videos ... --out data/myclips`,
# hand tracked by the learned tracker `mediapipe` (MediaPipe Hands; CamShift puts the box on the forearm in real
# video, see benchmarks/tracking_iou.md), or `tracker: boxes` when the import got box files; HOG features, the paper's
# LSTM; leave-one-subject-out (`manipred crossval`), or `split: predefined` with a split column.
seed_everything: 0
trainer:
  max_epochs: 20
  default_root_dir: runs/own_videos
  accelerator: cpu
data:
  dataset: {name: manifest, root: data/myclips}
  tracker: mediapipe
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  label_space: object
  batch_size: 10
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 32, hidden: 32}
    heads:
      action: {name: action}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.003}
