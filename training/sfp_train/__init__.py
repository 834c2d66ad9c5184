"""PyTorch reference for Shifted Flow Policies (see docs/spec.md): the contract the Rust runtime is tested against."""

from .bundle import load_bundle, save_bundle
from .config import SfpConfig
from .model import ConditionalUnet1D
from .policy import LinearNormalizer, LossTerms, SfpPolicy, SfpSampler

__all__ = [
    "ConditionalUnet1D", "LinearNormalizer", "LossTerms", "SfpConfig", "SfpPolicy",
    "SfpSampler", "load_bundle", "save_bundle",
]
