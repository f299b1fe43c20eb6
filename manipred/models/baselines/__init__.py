"""Classical baselines of the paper (SVM with sliding-window majority vote, 5-state GMM-HMM), both on
PCA-128 features, as plain estimators behind ``SequenceBaseline`` (registered as baseline "svm"/"hmm")."""
from manipred.models.baselines.base import PCAStep, SequenceBaseline
from manipred.models.baselines.hmm import HMMBaseline
from manipred.models.baselines.svm import SVMBaseline

__all__ = ["SequenceBaseline", "PCAStep", "SVMBaseline", "HMMBaseline"]
