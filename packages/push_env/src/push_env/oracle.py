"""A scripted demonstrator for BlockPush, reading the privileged state the env puts in ``info``.

Each step it recomputes a plan from the state, so it needs no memory beyond a push/approach
flag (with hysteresis):

* Block plan: the target block goes to a point just short of the rod, on the rod's free side
  nearest the block (another block may lean on the rod), in a straight line unless a block or
  the rod stands in that corridor; then the block is first pushed to a via point beside that
  obstacle, on the side that stays on the board.
* Push direction: toward the block's goal, turned just enough that the effector can get
  behind the block (a block near an edge is first slid along it).
* Approach: the effector goes to a pre-push point behind the block, walking around the target
  block (which it must not nudge), the other blocks and the rod: a tangent detour around the
  first circle that the straight path would cross, or a walk along that circle when close.
* Push: once behind the block and on the line, it pushes toward the point just behind the
  block, so a block that drifts or turns is steered back; it slows down near the rod and
  goes back to approach when the block slips off the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from push_env.env import MAX_ACTION, BlockPushEnv
from push_env.scene import BOARD_X, BOARD_Y, EFFECTOR_RADIUS, ROD_HALF_EXTENTS
from push_env.shapes import BlockSpec, footprint_radius

CONTROL_DT = 0.1  # s per env step


@dataclass(frozen=True)
class OracleConfig:
    """Speeds and distances of the scripted demonstrator (metres, seconds)."""

    approach_speed: float = 0.3
    """Effector speed while moving to the pre-push point (m/s)."""
    push_speed: float = 0.2
    """Effector speed while pushing (m/s)."""
    slow_speed: float = 0.1
    """Pushing speed within ``slow_distance`` of the rod (m/s)."""
    slow_distance: float = 0.1
    standoff: float = 0.03
    """How far behind the contact point the approach ends."""
    enter_push_lateral: float = 0.008
    """Largest lateral offset from the push line at which pushing starts."""
    leave_push_lateral: float = 0.02
    """Lateral offset at which a push is abandoned for a new approach."""
    clearance: float = 0.012
    """Free space kept between the effector and an obstacle while approaching."""
    noise_std: float = 0.0
    """Standard deviation of Gaussian noise added to each action (m), for diverse demos."""

    def __post_init__(self) -> None:
        for name in ("approach_speed", "push_speed", "slow_speed"):
            v = getattr(self, name)
            if not 0 < v * CONTROL_DT <= MAX_ACTION:
                raise ValueError(
                    f"{name} must be in (0, {MAX_ACTION / CONTROL_DT}] m/s, got {v}")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")


def _unit(v: np.ndarray) -> np.ndarray:
    n = math.hypot(v[0], v[1])
    return v / n if n > 1e-9 else np.zeros_like(v)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


BLOCK_EDGE_MARGIN = 0.05  # via points for the block stay this far inside the board
PREPUSH_EDGE_MARGIN = 0.005  # pre-push points must be this far inside the set-point range


# Candidate turns of the push direction, smallest first: 0, +10, -10, +20, ... degrees, as
# unit complex numbers (a rotation is then one multiplication).
_TURNS = np.exp(1j * np.radians([0] + [sign * d for d in range(10, 181, 10) for sign in (1, -1)]))
# Candidate sides of the rod from which the block arrives, relative to its bearing.
_SIDES = np.exp(1j * np.radians([0] + [sign * d for d in range(15, 181, 15) for sign in (1, -1)]))


def _on_board_mask(xy: np.ndarray, margin: float) -> np.ndarray:
    """``[N, 2]`` points -> ``[N]`` bool, True where at least ``margin`` inside the board."""
    return ((xy[:, 0] >= BOARD_X[0] + margin) & (xy[:, 0] <= BOARD_X[1] - margin)
            & (xy[:, 1] >= BOARD_Y[0] + margin) & (xy[:, 1] <= BOARD_Y[1] - margin))


def _reachable_direction(block: np.ndarray, direction: np.ndarray, behind: float
                         ) -> np.ndarray:
    """The push direction closest to ``direction`` whose pre-push point is on the board.

    A block near an edge cannot be pushed away from that edge (the effector cannot get
    behind it); pushing it at an angle slides it along and off the edge, after which the
    direct direction is reachable again.
    """
    turned = complex(direction[0], direction[1]) * _TURNS
    prepush = complex(block[0], block[1]) - behind * turned
    ok = _on_board_mask(np.stack([prepush.real, prepush.imag], axis=1), PREPUSH_EDGE_MARGIN)
    if not ok.any():
        return direction
    best = turned[np.argmax(ok)]
    return np.array([best.real, best.imag])


def _first_blocking_circle(start: np.ndarray, end: np.ndarray, centres: np.ndarray,
                           radii: np.ndarray) -> int | None:
    """Index of the nearest circle that the segment start->end crosses, or None.

    Circles that contain the end point are ignored (the goal lies there: go anyway), and so
    are circles whose centre lies behind the start (the path leads away from them).
    """
    seg = end - start
    length = math.hypot(seg[0], seg[1])
    if length < 1e-9 or len(centres) == 0:
        return None
    direction = seg / length
    rel = centres - start
    along = rel @ direction
    across = np.abs(rel[:, 0] * direction[1] - rel[:, 1] * direction[0])
    to_end = centres - end
    inside_end = np.hypot(to_end[:, 0], to_end[:, 1]) < radii
    hits = (across < radii) & (along > 0) & (along < length + radii) & ~inside_end
    if not hits.any():
        return None
    candidates = np.flatnonzero(hits)
    return int(candidates[np.argmin(along[candidates])])


def _merge_overlapping(centres: np.ndarray, radii: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Replace every pair of overlapping circles by one circle enclosing both, until none."""
    diff = centres[:, None] - centres[None]
    gaps = np.hypot(diff[..., 0], diff[..., 1]) + np.diag(np.full(len(radii), np.inf))
    if (gaps >= radii[:, None] + radii[None]).all():
        return centres, radii  # the usual case: nothing to merge
    circles = [(c.copy(), float(r)) for c, r in zip(centres, radii, strict=True)]
    merged = True
    while merged:
        merged = False
        for i in range(len(circles)):
            for j in range(i + 1, len(circles)):
                (ci, ri), (cj, rj) = circles[i], circles[j]
                gap = math.hypot(*(cj - ci))
                if gap >= ri + rj:
                    continue
                if gap + rj <= ri or gap + ri <= rj:  # one inside the other
                    circles[i] = (ci, ri) if ri >= rj else (cj, rj)
                else:
                    radius = (gap + ri + rj) / 2
                    circles[i] = (ci + (cj - ci) / gap * (radius - ri), radius)
                del circles[j]
                merged = True
                break
            if merged:
                break
    return np.array([c for c, _ in circles]), np.array([r for _, r in circles])


class PushOracle:
    """Scripted pushing policy for :class:`~push_env.env.BlockPushEnv` (wrapped or not).

    Example:
        >>> env = gym.make("BlockPush8-v0")
        >>> oracle = PushOracle(env)
        >>> obs, info = env.reset(seed=0)
        >>> oracle.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(oracle.act(obs, info))

    Args:
        env: the environment; only its block set is read, the state comes from ``info``.
        config: speeds, distances and action noise.
        seed: seed of the noise generator (see :meth:`reset`).
    """

    def __init__(self, env: gym.Env, config: OracleConfig | None = None, seed: int | None = None):
        base = env.unwrapped
        if not isinstance(base, BlockPushEnv):
            raise TypeError(f"PushOracle needs a BlockPushEnv, got {type(base).__name__}")
        self.config = config or OracleConfig()
        self.radii = np.array([
            footprint_radius(BlockSpec.from_name(n).shape) for n in base.block_names])
        # Effector centre to block centre when they touch, roughly: the effector radius plus
        # the block's mean half-width (about 85% of its bounding radius).
        self.push_offsets = EFFECTOR_RADIUS + 0.85 * self.radii
        self.rod_radius = float(np.hypot(*ROD_HALF_EXTENTS[:2]))
        self._rng = np.random.default_rng(seed)
        self._pushing = False

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` reseeds the action noise."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._pushing = False

    # ----------------------------------------------------------------------------- acting
    def act(self, obs: dict[str, Any], info: dict[str, Any]) -> np.ndarray:
        """The next action, ``[2]`` float32, from an observation and its ``info``."""
        target = int(obs["target"])
        setpoint = np.asarray(obs["effector_target_translation"], dtype=np.float64)
        effector = np.asarray(info["effector_translation"], dtype=np.float64)
        blocks = np.asarray(info["block_translations"], dtype=np.float64)
        rod = np.asarray(info["rod_translation"], dtype=np.float64)

        block = blocks[target]
        goal = self._block_goal(target, blocks, rod)
        offset = self.push_offsets[target]
        direction = _reachable_direction(block, _unit(goal - block),
                                         offset + self.config.standoff)
        rel = effector - block
        along = float(rel @ direction)  # negative when the effector is behind the block
        lateral = abs(_cross(direction, rel))

        cfg = self.config
        if self._pushing:
            # Keep pushing while behind the centre: the effector may sink into a moon's hollow.
            self._pushing = along < -0.003 and lateral < cfg.leave_push_lateral
        else:
            behind = -(offset + cfg.standoff + 0.02) < along < -0.5 * offset
            self._pushing = behind and lateral < cfg.enter_push_lateral

        if self._pushing:
            near = math.hypot(*(rod - block)) < cfg.slow_distance
            speed = cfg.slow_speed if near else cfg.push_speed
            # Aim at the contact point moved forward: the effector leans into the block and
            # steers it back onto the line when it drifts.
            waypoint = block - direction * offset + direction * 0.05
        else:
            speed = cfg.approach_speed
            prepush = block - direction * (offset + cfg.standoff)
            waypoint = self._route(effector, prepush, target, blocks, rod)
        action = self._move(setpoint, effector, waypoint, speed)
        if cfg.noise_std > 0:
            action = action + self._rng.normal(0.0, cfg.noise_std, size=2)
        return np.clip(action, -MAX_ACTION, MAX_ACTION).astype(np.float32)

    # ----------------------------------------------------------------------------- planning
    def _block_goal(self, target: int, blocks: np.ndarray, rod: np.ndarray) -> np.ndarray:
        """Where to push the target block next.

        The end point lies just short of the rod, on the free side closest to the block's
        bearing (another block may sit against the rod); if a block or the rod itself stands
        in the corridor to it, the goal is a via point beside that obstacle.
        """
        block = blocks[target]
        others = [i for i in range(len(blocks)) if i != target]
        end = self._approach_point(target, block, blocks[others], rod)
        centres = np.vstack([blocks[others], rod[None]])
        radii = np.append(self.radii[others], self.rod_radius) + self.radii[target] + 0.005
        hit = _first_blocking_circle(block, end, centres, radii)
        if hit is None:
            return end
        centre, radius = centres[hit], radii[hit]
        direction = _unit(end - block)
        left = np.array([-direction[1], direction[0]])
        # Pass on the obstacle's far side from the line, unless that leaves the board.
        sides = (-left, left) if _cross(direction, centre - block) > 0 else (left, -left)
        for side in sides:
            via = centre + side * (radius + 0.02)
            if _on_board_mask(via[None], BLOCK_EDGE_MARGIN)[0]:
                return via
        return end  # both ways run off the board: push straight and shove the obstacle

    def _approach_point(self, target: int, block: np.ndarray, others: np.ndarray,
                        rod: np.ndarray) -> np.ndarray:
        """A point 1 cm short of touching the rod, on a side that no other block occupies."""
        reach = self.radii[target] + self.rod_radius + 0.01  # < 5 cm: success on arrival
        bearing = complex(*_unit(block - rod))
        sides = complex(rod[0], rod[1]) + reach * bearing * _SIDES
        points = np.stack([sides.real, sides.imag], axis=1)
        ok = _on_board_mask(points, BLOCK_EDGE_MARGIN / 2)
        if len(others):
            diff = points[:, None] - others[None]
            gaps = np.hypot(diff[..., 0], diff[..., 1])
            ok &= (gaps >= self.radii[target] + 0.03).all(axis=1)
        return points[np.argmax(ok)] if ok.any() else rod

    def _route(self, effector: np.ndarray, goal: np.ndarray, target: int, blocks: np.ndarray,
               rod: np.ndarray) -> np.ndarray:
        """Next waypoint toward ``goal``, detouring around the first obstacle in the way.

        The target block comes first: while it is in the way the effector walks around it
        and may brush other blocks (light, and out of the task). Otherwise the other blocks
        and the rod are obstacles, overlapping ones merged so that no gap too narrow to pass
        traps the effector between two detours.
        """
        cfg = self.config
        # The target block is walked around at a larger berth, so it is not nudged.
        target_radius = self.radii[target] + EFFECTOR_RADIUS + cfg.clearance + 0.005
        if _first_blocking_circle(effector, goal, blocks[target][None],
                                  np.array([target_radius])) is not None:
            return self._detour(effector, goal, blocks[target], target_radius)
        others = [i for i in range(len(blocks)) if i != target]
        centres = np.vstack([blocks[others], rod[None]])
        radii = np.append(self.radii[others], self.rod_radius) + EFFECTOR_RADIUS + cfg.clearance
        centres, radii = _merge_overlapping(centres, radii)
        hit = _first_blocking_circle(effector, goal, centres, radii)
        if hit is None:
            return goal
        waypoint = self._detour(effector, goal, centres[hit], radii[hit])
        if _first_blocking_circle(effector, waypoint, blocks[target][None],
                                  np.array([target_radius])) is not None:
            # The way around the obstacle leads into the target: go around the target.
            return self._detour(effector, waypoint, blocks[target], target_radius)
        return waypoint

    def _detour(self, effector: np.ndarray, goal: np.ndarray, centre: np.ndarray,
                radius: float) -> np.ndarray:
        """A waypoint that takes the effector around one circular obstacle toward the goal."""
        away = effector - centre
        if math.hypot(away[0], away[1]) < 1.2 * radius:
            # Close to the obstacle: walk along a circle around it toward the goal's side.
            follow = 1.25 * radius
            angle = np.arctan2(away[1], away[0])
            to_goal = goal - centre
            turn = np.angle(np.exp(1j * (np.arctan2(to_goal[1], to_goal[0]) - angle)))
            step = self.config.approach_speed * CONTROL_DT / follow
            angle += np.sign(turn) * min(step, abs(turn))
            return centre + follow * np.array([np.cos(angle), np.sin(angle)])
        direction = _unit(goal - effector)
        side = _unit(away - (away @ direction) * direction)
        if not side.any():
            side = np.array([-direction[1], direction[0]])
        # A point on a slightly larger circle, on the side the effector is already on.
        return centre + side * radius * 1.3

    @staticmethod
    def _move(setpoint: np.ndarray, effector: np.ndarray, waypoint: np.ndarray,
              speed: float) -> np.ndarray:
        """A set-point change of at most ``speed * dt`` toward the waypoint.

        The step is taken from the measured effector, so that a set-point that ran ahead of
        a blocked effector is pulled back instead of winding up.
        """
        waypoint = np.clip(waypoint, (BOARD_X[0], BOARD_Y[0]), (BOARD_X[1], BOARD_Y[1]))
        delta = waypoint - effector
        step = speed * CONTROL_DT
        distance = math.hypot(delta[0], delta[1])
        if distance > step:
            delta = delta * (step / distance)
        return effector + delta - setpoint
