"""Networks of cellctl: the fully convolutional mass estimator, EE heads and RND pair."""

from models.bundle import Bundle, BundleError, load_bundle, save_bundle
from models.estimator import ModelSet, Scores
from models.fcn import LATTICE_PX, PATCH_PX, ErrorHead, FCNet, NetConfig

__all__ = ["Bundle", "BundleError", "ErrorHead", "FCNet", "LATTICE_PX", "ModelSet",
           "NetConfig", "PATCH_PX", "Scores", "load_bundle", "save_bundle"]
