"""BlockPush: push one of several coloured blocks to a purple rod with an xArm6."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from push_env.geometry import BOARD_X, BOARD_Y, MAX_ACTION, SUCCESS_DISTANCE
from push_env.registration import BLOCK_SETS
from push_env.sampling import SceneLayout, sample_layout
from push_env.scene import Camera, Scene, display_available
from push_env.shapes import BlockSpec

BLOCKS_1 = BLOCK_SETS["BlockPush1-v0"]
BLOCKS_4 = BLOCK_SETS["BlockPush4-v0"]
BLOCKS_8 = BLOCK_SETS["BlockPush8-v0"]

SETTLE_SUBSTEPS = 12
MAX_IMAGE_SIDE = 2048

# The effector can be pushed slightly past the clipped set-point; its observed position is
# bounded by the board plus this margin.
_EFFECTOR_MARGIN = 0.05


def _check_image_size(image_size: Any) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in image_size)
        ok = all(float(v) == int(v) for v in image_size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (8 <= h <= MAX_IMAGE_SIDE and 8 <= w <= MAX_IMAGE_SIDE):
        raise ValueError(
            f"image_size must be two integers (H, W) in [8, {MAX_IMAGE_SIDE}], got {image_size!r}")
    return h, w


class BlockPushEnv(gym.Env[dict[str, Any], np.ndarray]):
    """An xArm6 with a cylinder end effector pushes a target block to a purple rod.

    ## Description
    A board holds ``n`` blocks (moons, cubes, stars and pentagons in red, blue, green and
    yellow, 4-5 cm across) and a fixed purple rod. The agent moves the effector's set-point in
    the board plane and must push the target block, named in the observation, to the rod.
    PyBullet simulates the scene; each step renders one RGB frame from a fixed camera.

    ## Action Space
    ``Box(-0.1, 0.1, (2,), float32)``: the change of the effector set-point (x, y) in metres.
    Actions outside the box are clipped to it; the set-point is clipped to the board,
    x in [0.15, 0.60], y in [-0.3048, 0.3048]. NaN, inf or a wrong shape raise ValueError.
    Control runs at 10 Hz: 24 physics substeps of 1/240 s a step.

    ## Observation Space
    | key | space | meaning |
    |---|---|---|
    | ``rgb`` | ``Box(0, 255, (H, W, 3), uint8)`` | camera frame, default 180x320 |
    | ``target`` | ``Discrete(n)`` | index of the target block in ``block_names`` |
    | ``effector_translation`` | ``Box((2,), float32)`` | measured effector xy (m) |
    | ``effector_target_translation`` | ``Box((2,), float32)`` | effector set-point xy (m) |

    Positions are in the robot base frame: x away from the robot, y to its left.

    ## Rewards
    1 on the step that solves the task, 0 otherwise.

    ## Starting State
    Effector, rod and blocks are placed 8 cm inside the board's edges without overlap, with
    random block yaws; the target block starts at least 15 cm from the rod. The scene then
    settles for a few substeps.

    ## Episode End
    Terminated when the target block's centre is within 0.05 m of the rod (success).
    Truncated after 200 steps by the registered ``TimeLimit``.

    ## Info
    ``block_translations`` ``[n, 2]``, ``block_yaws`` ``[n]``, ``effector_translation``,
    ``rod_translation``, ``target_name``, ``distance_to_goal``, ``success`` (and SB3's
    ``is_success``); ``segmentation`` ``[H, W]`` int32 when ``segmentation=True``, whose ids
    index ``segmentation_names`` (0 background, 1..n blocks, then rod, effector, arm).

    ## Arguments
    ``blocks``: block names ``"<colour>_<shape>"``; ``image_size=(H, W)``: the frame size,
    the field of view fixed so every size sees the whole board; ``target``: a block name to
    always push (default: drawn per episode); ``segmentation`` (a bool): add GT segmentation
    to ``info`` each step; ``render_mode``: ``"rgb_array"`` or ``"human"`` (PyBullet's GUI;
    without a display it warns and runs headless); ``num_blocks``: the block count the
    registered id stands for (set by the registration: ``gym.make("BlockPush4-v0",
    blocks=...)`` must name 4 blocks, in any choice and order).

    ## Version History
    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        blocks: Sequence[str] = BLOCKS_8,
        image_size: Sequence[int] = (180, 320),
        target: str | None = None,
        segmentation: bool = False,
        render_mode: str | None = None,
        num_blocks: int | None = None,
    ):
        if isinstance(blocks, str) or not blocks:
            raise ValueError(f"blocks must be a non-empty sequence of block names, got {blocks!r}")
        if num_blocks is not None and len(blocks) != num_blocks:
            raise ValueError(
                f"this env id has {num_blocks} blocks, but blocks={tuple(blocks)!r} names "
                f"{len(blocks)}: name {num_blocks} blocks, use the id with {len(blocks)} "
                f"blocks, or make push_env.BlockPushEnv(blocks=...) directly")
        specs = tuple(BlockSpec.from_name(str(name)) for name in blocks)
        self.block_names: tuple[str, ...] = tuple(s.name for s in specs)
        if len(set(self.block_names)) != len(self.block_names):
            raise ValueError(f"block names must be distinct, got {list(self.block_names)}")
        if target is not None and target not in self.block_names:
            raise ValueError(f"target {target!r} is not one of the blocks {list(self.block_names)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}")
        self.image_size = _check_image_size(image_size)
        self.fixed_target = target
        if not isinstance(segmentation, bool | np.bool_):
            raise TypeError(f"segmentation must be a bool, got {segmentation!r}")
        self.with_segmentation = bool(segmentation)
        self.render_mode = render_mode

        n = len(specs)
        h, w = self.image_size
        effector_low = np.array([BOARD_X[0], BOARD_Y[0]], dtype=np.float32)
        effector_high = np.array([BOARD_X[1], BOARD_Y[1]], dtype=np.float32)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "target": spaces.Discrete(n),
            "effector_translation": spaces.Box(
                effector_low - _EFFECTOR_MARGIN, effector_high + _EFFECTOR_MARGIN),
            "effector_target_translation": spaces.Box(effector_low, effector_high),
        })
        self.action_space = spaces.Box(-MAX_ACTION, MAX_ACTION, (2,), np.float32)

        gui = render_mode == "human"
        if gui and not display_available():
            # Degrade rather than fail, so headless tools (Gymnasium's check_env builds every
            # listed render mode) still run; render() returns None as in any "human" mode.
            warnings.warn(
                "render_mode='human' needs a display (DISPLAY is not set): running headless "
                "without PyBullet's GUI; use render_mode='rgb_array' to get frames", stacklevel=2)
            gui = False
        self.scene = Scene(specs, gui=gui)
        self.camera = Camera.for_size(self.image_size)
        self.segmentation_names: tuple[str, ...] = self.scene.segmentation_names
        self.segmentation_ids: dict[str, int] = dict(self.scene.segmentation_ids)
        """``{name: id}`` of :attr:`segmentation_names` (see :mod:`push_env.segmentation`)."""
        self._layout: SceneLayout | None = None
        self._setpoint = np.zeros(2)
        self._target = 0
        self._frame: np.ndarray | None = None
        self._segmentation: np.ndarray | None = None

    # ----------------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._check_open("reset")
        super().reset(seed=seed)
        n = len(self.block_names)
        if self.fixed_target is not None:
            self._target = self.block_names.index(self.fixed_target)
        else:
            self._target = int(self.np_random.integers(n))
        self._layout = sample_layout(
            self.np_random, [s.shape for s in self.scene.blocks], self._target)
        scene = self.scene
        scene.reset_world()
        scene.place_rod(self._layout.rod_xy)
        scene.place_blocks(self._layout.block_xy, self._layout.block_yaw)
        scene.teleport_effector(self._layout.effector_xy)
        scene.simulate(SETTLE_SUBSTEPS)
        self._setpoint = self._layout.effector_xy.copy()
        self._observe()
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        self._check_open("step")
        if self._layout is None:
            raise RuntimeError("BlockPushEnv.step() called before reset(): call reset() first")
        action = self._check_action(action)
        self._setpoint = np.clip(
            self._setpoint + action, (BOARD_X[0], BOARD_Y[0]), (BOARD_X[1], BOARD_Y[1]))
        self.scene.drive_effector(self._setpoint)
        self.scene.simulate()
        self._observe()
        info = self._info()
        terminated = bool(info["success"])
        return self._observation(), float(terminated), terminated, False, info

    def render(self) -> np.ndarray | None:
        """The current frame (``"rgb_array"``), the same array as ``obs["rgb"]``."""
        if self.render_mode == "rgb_array":
            if self._frame is None:
                raise RuntimeError("render() called before reset(): call reset() first")
            return self._frame
        return None

    def segmentation(self) -> np.ndarray:
        """GT instance segmentation of the current frame, ``[H, W]`` int32.

        Ids index :attr:`segmentation_names`: 0 background (board, floor), 1..n the blocks in
        :attr:`block_names` order, then the rod, the effector and the arm. Free when the env
        was made with ``segmentation=True``; otherwise this renders the frame once more.
        """
        self._check_open("segmentation")
        if self._layout is None:
            raise RuntimeError("segmentation() called before reset(): call reset() first")
        if self._segmentation is None:
            _, self._segmentation = self.scene.render(self.camera, segmentation=True)
        return self._segmentation

    def close(self) -> None:
        if getattr(self, "scene", None) is not None:
            self.scene.close()
            self.scene = None

    def __reduce_ex__(self, protocol: object) -> tuple:
        # copy, deepcopy and pickle all come here: a copy would hold this env's PyBullet client
        # and drive its simulator, and a client cannot leave its process.
        name = self.spec.id if self.spec is not None else type(self).__name__
        raise TypeError(f"{name} cannot be copied or pickled: its simulator is a PyBullet "
                        f"client of this process; make a new env with gym.make({name!r}, ...) "
                        "and reset it with the same seed instead")

    def _check_open(self, method: str) -> None:
        if self.scene is None:
            raise RuntimeError(
                f"BlockPushEnv.{method}() called after close(): the simulator is gone; make a "
                "new env with gym.make(...)")

    # ----------------------------------------------------------------------------- state
    @property
    def setpoint(self) -> np.ndarray:
        """The effector set-point xy (m), the integral of the clipped actions."""
        return self._setpoint.copy()

    @property
    def target_index(self) -> int:
        return self._target

    def state(self) -> dict[str, np.ndarray]:
        """Privileged ground truth: block xy ``[n, 2]`` and yaw ``[n]``, effector and rod xy."""
        self._check_open("state")
        block_xy, block_yaw = self.scene.block_poses()
        return {
            "block_translations": block_xy,
            "block_yaws": block_yaw,
            "effector_translation": self.scene.effector_xy(),
            "rod_translation": self.scene.rod_xy(),
        }

    # ----------------------------------------------------------------------------- helpers
    def _check_action(self, action: Any) -> np.ndarray:
        raw = np.asarray(action)
        # Integers and floats are real numbers; bools, complex numbers and objects are not,
        # and a float64 cast would silently turn True into 1.0 and drop an imaginary part.
        if raw.dtype.kind not in "iuf":
            raise ValueError(
                f"action must be a real numeric array of shape (2,), got dtype {raw.dtype}: "
                f"{action!r}")
        a = raw.astype(np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {a.shape}: {action!r}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {action!r}")
        return np.clip(a, -MAX_ACTION, MAX_ACTION)

    def _observe(self) -> None:
        self._frame, self._segmentation = self.scene.render(
            self.camera, segmentation=self.with_segmentation)

    def _observation(self) -> dict[str, Any]:
        eff_space = self.observation_space["effector_translation"]
        effector = np.clip(self.scene.effector_xy(), eff_space.low, eff_space.high)
        return {
            "rgb": self._frame,
            "target": np.int64(self._target),
            "effector_translation": effector.astype(np.float32),
            "effector_target_translation": self._setpoint.astype(np.float32),
        }

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = self.state()
        distance = float(np.linalg.norm(
            info["block_translations"][self._target] - info["rod_translation"]))
        info["target_name"] = self.block_names[self._target]
        info["distance_to_goal"] = distance
        info["success"] = info["is_success"] = distance < SUCCESS_DISTANCE
        if self.with_segmentation:
            info["segmentation"] = self._segmentation
        return info
