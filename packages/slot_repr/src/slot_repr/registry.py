"""Which model each config builds, and the names checkpoints and the CLI use for them.

A config determines its model: code builds and recognises encoders through this table and
never branches on a model's name.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from typing import Any

from slot_repr.autoencoder import AutoencoderConfig, ConvAutoencoder
from slot_repr.interface import Encoder
from slot_repr.moco import MoCo, MoCoConfig
from slot_repr.modules import EncoderSettings
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder, SlotAttentionConfig

MODELS: dict[type[EncoderSettings], type] = {
    SlotAttentionConfig: SlotAttentionAutoEncoder,
    AutoencoderConfig: ConvAutoencoder,
    MoCoConfig: MoCo,
}
NAMES: dict[type[EncoderSettings], str] = {
    SlotAttentionConfig: "slot",
    AutoencoderConfig: "ae",
    MoCoConfig: "moco",
}
"""The name of each model kind in checkpoints (``config.json``) and on the command line."""


def _registered(config_type: type) -> type[EncoderSettings]:
    for cls in config_type.__mro__:  # a subclass of a registered config builds its model
        if cls in MODELS:
            return cls
    raise TypeError(f"not a slot_repr model config: {config_type.__name__} (expected one of "
                    f"{[c.__name__ for c in MODELS]} or a subclass)")


def build(config: EncoderSettings) -> Encoder:
    """A new, randomly initialised model of ``config``."""
    return MODELS[_registered(type(config))](config)


def config_name(config: EncoderSettings) -> str:
    return NAMES[_registered(type(config))]


def model_name(model: object) -> str:
    """The registered name of ``model``'s kind (subclasses included)."""
    for config_cls, model_cls in MODELS.items():
        if isinstance(model, model_cls):
            return NAMES[config_cls]
    raise TypeError(f"not a slot_repr model: {type(model).__name__}")


def config_from_dict(name: str, values: dict[str, Any]) -> EncoderSettings:
    by_name = {n: c for c, n in NAMES.items()}
    if name not in by_name:
        raise ValueError(f"unknown model {name!r}: expected one of {list(by_name)}")
    config_cls = by_name[name]
    if hasattr(config_cls, "from_dict"):  # nested settings, older layouts
        return config_cls.from_dict(values)
    known = {f.name for f in fields(config_cls)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"unknown {name} config fields {sorted(unknown)}")
    return config_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def config_to_dict(config: EncoderSettings) -> dict[str, Any]:
    """A config as JSON values (nested settings as objects)."""
    return _json(asdict(config))


def _json(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    return list(value) if isinstance(value, tuple) else value
