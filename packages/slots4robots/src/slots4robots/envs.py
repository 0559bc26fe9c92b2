"""The env a policy acts in, built without torch (env worker processes import only this), and
the record a saved policy keeps of it (``env.json``: env id, frame size, representation)."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import gymnasium as gym

from push_env.observations import SEGMENTATION_KEY, STATE_KEY, GroundTruthObservation

ENV_FILE = "env.json"
STATE_ONLY_IMAGE_SIZE = (64, 128)
"""The camera size for policies that read no image (the frames go to videos only)."""


def make_env(env_id: str, image_size: tuple[int, int] | None, keys: tuple[str, ...],
             oracle: bool = False) -> gym.Env:
    """The env a policy reading ``keys`` is evaluated in (the oracle's too)."""
    import push_env  # noqa: F401  (registers the envs in a worker process)

    segmentation = SEGMENTATION_KEY in keys
    kwargs = {"image_size": tuple(image_size)} if image_size else {}
    env = gym.make(env_id, segmentation=segmentation, **kwargs)
    if STATE_KEY in keys or segmentation or oracle:
        env = GroundTruthObservation(env, state=STATE_KEY in keys, segmentation=segmentation,
                                     oracle=oracle)
    return env


def env_factory(env_id: str, image_size: tuple[int, int] | None, keys: tuple[str, ...],
                oracle: bool = False):
    """A picklable ``make_env`` for worker processes."""
    return functools.partial(make_env, env_id, image_size, tuple(keys), oracle)


def env_record(env_id: str, image_size: tuple[int, int], representation: str
               ) -> dict[str, Any]:
    """What a saved policy keeps of the env it learned from: the frames' size its inputs
    (and encoder) read, and the representation."""
    return {"env_id": env_id, "image_size": list(image_size), "representation": representation}


def beside_policy(spec: str | Path, name: str) -> Path | None:
    """The file ``name`` of a saved policy folder, or of a run's ``best/`` or ``final/``."""
    folder = Path(spec)
    for path in (folder / name, folder / "best" / name, folder / "final" / name):
        if path.is_file():
            return path
    return None


def read_env_record(spec: str | Path) -> dict[str, Any] | None:
    """A policy's env record: ``env.json`` beside it (:func:`beside_policy`), else the
    ``dataset`` entry of its run's ``run.json`` (runs saved before policies described
    themselves); None when neither is there."""
    folder, path = Path(spec), beside_policy(spec, ENV_FILE)
    if path is not None:
        return _json_object(path)
    for run in (folder / "run.json", folder.parent / "run.json"):
        if run.is_file() and isinstance(dataset := _json_object(run).get("dataset"), dict) \
                and "env_id" in dataset:
            return {"env_id": dataset["env_id"], "image_size": None,
                    "representation": dataset.get("representation")}
    return None


def own_env_id(spec: str | Path, how: str = "pass env_id") -> str:
    """The env id a policy learned from, or a ValueError that says ``how`` to name one."""
    record = read_env_record(spec)
    if record is None:
        raise ValueError(f"{spec} records no env (no env.json, no run.json beside it): {how}")
    return record["env_id"]


def _json_object(path: Path) -> dict[str, Any]:
    # not ibc_policy.files.read_json_object: importing ibc_policy imports torch
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not readable JSON ({e}); restore it or retrain") from e
    if not isinstance(value, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(value).__name__}")
    return value
