"""push_env: BlockPush, multi-block pushing Gymnasium environments on PyBullet.

Importing the package registers ``BlockPush1-v0``, ``BlockPush4-v0`` and ``BlockPush8-v0``.
The simulator is imported lazily: ``push_env.BlockPushEnv`` and ``push_env.PushOracle`` load
PyBullet on first use, so modules that only read data work where PyBullet is absent.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from push_env.registration import register_envs

if TYPE_CHECKING:
    from push_env.env import BLOCKS_1, BLOCKS_4, BLOCKS_8, BlockPushEnv
    from push_env.oracle import OracleConfig, PushOracle

__version__ = "0.1.0"
__all__ = [
    "BLOCKS_1", "BLOCKS_4", "BLOCKS_8", "BlockPushEnv", "OracleConfig", "PushOracle",
    "__version__",
]

_LAZY = {
    "BlockPushEnv": "push_env.env",
    "BLOCKS_1": "push_env.env",
    "BLOCKS_4": "push_env.env",
    "BLOCKS_8": "push_env.env",
    "PushOracle": "push_env.oracle",
    "OracleConfig": "push_env.oracle",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'push_env' has no attribute {name!r}")


register_envs()
