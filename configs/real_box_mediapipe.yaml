# The learned hand tracker on real video: MediaPipe Hands (palm detection + 21 landmarks, run by LiteRT; needs
# the extra manipred[hands], which .[dev] includes) on tests/data/box.mp4, cut into four short demo sequences
# (tests/data/box_clip: 2 subjects x lift/tilt; the labels only exercise the pipeline, they are not a
# benchmark). HOG on the hand patch, the paper's LSTM. Run from the repository root:
#   manipred extract --config configs/real_box_mediapipe.yaml
#   manipred fit --config configs/real_box_mediapipe.yaml
#   manipred stream --ckpt runs/real_box_mediapipe/model.ckpt --source tests/data/box.mp4 --video overlay.mp4
seed_everything: 0
trainer:
  max_epochs: 5
  default_root_dir: runs/real_box_mediapipe
  accelerator: cpu
data:
  dataset: {name: manifest, root: tests/data/box_clip}
  tracker: {name: mediapipe, hold_frames: 10}
  backbone: hog
  crop: {scale: 1.6}
  split: loso
  fold: -1
  label_space: object
  batch_size: 2
model:
  class_path: manipred.models.module.ManipulationModule
  init_args:
    encoder: {name: lstm, proj: 16, hidden: 16}
    heads:
      action: {name: action}
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 0.003}
