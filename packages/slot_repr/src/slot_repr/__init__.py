"""slot_repr: self-supervised object-aware representations for slots4robots.

Slot Attention with learnable fixed slots (:class:`SlotAttentionAutoEncoder`), the
autoencoder and MoCo v2 baselines, their training (:mod:`slot_repr.training`), FG-ARI
(:mod:`slot_repr.metrics`), safetensors checkpoints (:func:`load_encoder`) and frozen-encoder
observation wrappers (:mod:`slot_repr.wrappers`; SB3 extractor in :mod:`slot_repr.sb3`), their
encoding without an env (:class:`FrozenFeatures`) and a disk cache of a dataset's features
(:mod:`slot_repr.feature_cache`).
"""

from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.checkpoint import CheckpointError, load_encoder, save_checkpoint
from slot_repr.metrics import adjusted_rand_index, fg_ari
from slot_repr.moco import MoCo, MoCoConfig
from slot_repr.slot_attention import SlotAttention
from slot_repr.slot_autoencoder import (
    SlotAttentionAutoEncoder,
    SlotAttentionConfig,
    SlotReading,
    SlotTraining,
    with_reading,
)
from slot_repr.wrappers import (
    AutoencoderFeatureWrapper,
    FrozenFeatures,
    GTSegmentationWrapper,
    MoCoFeatureWrapper,
    SlotFeatureWrapper,
    SlotMaskWrapper,
    SlotTokenWrapper,
)

__version__ = "0.1.0"
__all__ = [
    "AutoencoderConfig", "AutoencoderFeatureWrapper", "CheckpointError", "ConvAutoencoder",
    "FrozenFeatures", "GTSegmentationWrapper", "MoCo", "MoCoConfig", "MoCoFeatureWrapper",
    "SlotAttention", "SlotAttentionAutoEncoder", "SlotAttentionConfig", "SlotFeatureWrapper",
    "SlotMaskWrapper", "SlotReading", "SlotTokenWrapper", "SlotTraining", "with_reading",
    "adjusted_rand_index", "fg_ari", "load_encoder", "save_checkpoint", "__version__",
]
