"""Imports every built-in module that registers components (the registry loads this once, lazily)."""
import importlib

MODULES = (
    "manipred.features.tracking.boxes",
    "manipred.features.tracking.camshift",
    "manipred.features.tracking.mediapipe_hands",
    "manipred.features.backbones.hog",
    "manipred.features.backbones.efficientnet_lite",
    "manipred.features.backbones.vgg",
    "manipred.features.backbones.timm_backbone",
    "manipred.models.encoders",
    "manipred.models.rocket",
    "manipred.models.heads",
    "manipred.models.baselines.svm",
    "manipred.models.baselines.hmm",
    "manipred.data.datasets",
    "manipred.data.synth.dataset",
    "manipred.decision.stable",
    "manipred.decision.threshold",
    "manipred.decision.teaser",
)

for _m in MODULES:
    importlib.import_module(_m)
