"""Model names, configs and classes, so checkpoints and the CLI can rebuild any model."""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any

from torch import nn

from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.moco import MoCo, MoCoConfig
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder, SlotAttentionConfig

MODELS: dict[str, tuple[type, type[nn.Module]]] = {
    "slot": (SlotAttentionConfig, SlotAttentionAutoEncoder),
    "ae": (AutoencoderConfig, ConvAutoencoder),
    "moco": (MoCoConfig, MoCo),
}


def model_name(model: nn.Module) -> str:
    for name, (_, cls) in MODELS.items():
        if type(model) is cls:
            return name
    raise TypeError(f"not a slot_repr model: {type(model).__name__}")


def config_from_dict(name: str, values: dict[str, Any]):
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}: expected one of {list(MODELS)}")
    config_cls = MODELS[name][0]
    known = {f.name for f in fields(config_cls)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"unknown {name} config fields {sorted(unknown)}")
    return config_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def build(name: str, config) -> nn.Module:
    return MODELS[name][1](config)


def config_to_dict(config) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
