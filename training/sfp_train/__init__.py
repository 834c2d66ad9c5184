"""PyTorch reference for Shifted Flow Policies (see docs/spec.md): the contract the Rust runtime is tested against."""

import os as _os

# torch's OpenMP threads spin-wait by default; on a machine whose cores are busy elsewhere that
# makes a training step 10-50x slower (training/README.md, "Speed"). libgomp reads the policy
# once, when torch loads it, so it is set here, before the first torch import; a value the
# user exported is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .bundle import load_bundle, save_bundle
from .config import SfpConfig
from .model import ConditionalUnet1D
from .policy import LinearNormalizer, LossTerms, SfpPolicy, SfpSampler

__all__ = [
    "ConditionalUnet1D", "LinearNormalizer", "LossTerms", "SfpConfig", "SfpPolicy",
    "SfpSampler", "load_bundle", "save_bundle",
]
