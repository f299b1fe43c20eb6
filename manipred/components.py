"""Imports every built-in module that registers components (the registry loads this once, lazily)."""
import importlib

MODULES = (
    "manipred.tracking.boxes",
    "manipred.tracking.camshift",
    "manipred.tracking.mediapipe_hands",
    "manipred.backbones.hog",
    "manipred.backbones.efficientnet_lite",
    "manipred.backbones.vgg",
    "manipred.backbones.timm_backbone",
    "manipred.models.encoders",
    "manipred.models.rocket",
    "manipred.models.heads",
    "manipred.baselines.svm",
    "manipred.baselines.hmm",
    "manipred.data.datasets",
    "manipred.synth.dataset",
    "manipred.decision.stable",
    "manipred.decision.threshold",
    "manipred.decision.teaser",
)

for _m in MODULES:
    importlib.import_module(_m)
