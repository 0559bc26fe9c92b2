"""ibc_policy: Implicit Behavioral Cloning on images, frozen features and state.

Needs torch, gymnasium, numpy and safetensors only (no simulator): demonstrations arrive as
arrays (:class:`PolicyData`), observations as the env gives them.

    >>> from ibc_policy import PolicyConfig, TrainConfig, train
    >>> policy = train(PolicyConfig(...), TrainConfig(steps=1000), data, "runs/ibc")
    >>> action, state = policy.predict(obs, state, episode_start)
"""

from ibc_policy.config import (
    ImageInput,
    NetworkConfig,
    PolicyConfig,
    SamplerConfig,
    TokenInput,
    TrainConfig,
)
from ibc_policy.data import PolicyData
from ibc_policy.ensemble import PolicyEnsemble
from ibc_policy.evaluation import (
    ObservationActionPolicy,
    RandomPolicy,
    across_seeds,
    evaluate,
    make_vector_env,
    summarise,
    wilson_interval,
)
from ibc_policy.policy import (
    BasePolicy,
    IBCPolicy,
    MDNPolicy,
    MSEPolicy,
    PolicyFileError,
    load_policy,
    make_policy,
)
from ibc_policy.training import (
    RunExistsError,
    SettingsChangedError,
    load_run_policy,
    run_weights,
    shrinkage_gain,
    train,
)

__version__ = "0.1.0"
__all__ = [
    "BasePolicy", "IBCPolicy", "ImageInput", "MDNPolicy", "MSEPolicy", "NetworkConfig",
    "ObservationActionPolicy", "PolicyConfig", "PolicyData", "PolicyEnsemble", "PolicyFileError",
    "RandomPolicy", "RunExistsError", "SamplerConfig", "SettingsChangedError", "TokenInput",
    "TrainConfig",
    "across_seeds", "evaluate", "load_policy", "load_run_policy", "make_policy",
    "make_vector_env", "run_weights", "shrinkage_gain", "summarise", "train",
    "wilson_interval", "__version__",
]
