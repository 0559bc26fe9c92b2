"""The PyBullet scene of BlockPush: board, xArm6 with a cylinder effector, rod, blocks, camera.

This module owns every simulator call, so the Gymnasium env above it reads as task logic.
Geometry and timing come from :mod:`push_env.geometry` (language-table's board, effector and
10 Hz control); the effector cylinder hangs from link 6, held at z = 0.145 m.

Two choices keep a step cheap. The arm's detailed visual meshes (about 50k triangles) are
swapped for pybullet_data's own convex collision meshes of the same links (about 2.8k), which
look the same from the camera at a tenth of the rendering cost. The arm's links do not collide
(they stay above the 3.81 cm blocks); only the effector cylinder touches the scene.
"""

from __future__ import annotations

import atexit
import functools
import math
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from push_env.geometry import (
    BOARD_X,
    BOARD_Y,
    EFFECTOR_LENGTH,
    EFFECTOR_RADIUS,
    ROD_HALF_EXTENTS,
    SUBSTEPS,
    TIME_STEP,
)
from push_env.quiet import quiet_fds
from push_env.segmentation import segmentation_ids, segmentation_names
from push_env.shapes import (
    BLOCK_FRICTION,
    BLOCK_HEIGHT,
    BLOCK_MASS,
    ROD_COLOUR,
    BlockSpec,
    mesh_file,
)

with quiet_fds():  # the import prints PyBullet's build time
    import pybullet
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient

BOARD_COLOUR = (0.22, 0.22, 0.24, 1.0)
FLOOR_COLOUR = (0.55, 0.55, 0.58, 1.0)

EFFECTOR_Z = 0.145  # height of link 6, the cylinder's top
EFFECTOR_COLOUR = (0.85, 0.85, 0.85, 1.0)

# Language-table's camera: position (0.75, 0, 0.5), Euler (pi/5, pi, -pi/2), 180x320 with
# fx = fy = 0.803 * 320.
CAMERA_POSITION = (0.75, 0.0, 0.5)
CAMERA_EULER = (math.pi / 5, math.pi, -math.pi / 2)
REFERENCE_SIZE = (180, 320)
REFERENCE_FOCAL = 0.803 * 320

ARM_JOINTS = (1, 2, 3, 4, 5, 6)  # revolute joints; index 0 is the fixed world joint
LINK6 = 6
EFFECTOR_LINK = 7
ARM_REST_POSE = (0.0, -0.25, -1.1, 0.0, 1.35, 0.0)
ARM_FORCES = (50.0, 50.0, 32.0, 32.0, 32.0, 20.0)
EFFECTOR_DOWN = pybullet.getQuaternionFromEuler((math.pi, 0.0, 0.0))


def display_available() -> bool:
    """Whether PyBullet's GUI can open: on Linux it needs an X server (``DISPLAY``)."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY"))


def focal_length(image_size: tuple[int, int]) -> float:
    """Focal length in pixels for an image size.

    The reference 180x320 field of view is kept inside every frame: the focal length scales
    with the tighter of the two ratios, so a 160x320 or 256x256 image sees at least the
    reference view (and the whole board), never a crop of it.
    """
    h, w = image_size
    return REFERENCE_FOCAL * min(h / REFERENCE_SIZE[0], w / REFERENCE_SIZE[1])


@functools.cache
def _light_arm_urdf() -> Path:
    """The xArm6 URDF of pybullet_data, with light visuals and our cylinder at link 6.

    Mesh paths become absolute so the rewritten file can live in a temporary folder, written
    once per process and removed at exit.
    """
    xarm_dir = Path(pybullet_data.getDataPath()) / "xarm"
    text = (xarm_dir / "xarm6_robot_white.urdf").read_text()
    text = re.sub(
        r"package://xarm_description/meshes/xarm6/visual/(\w+)\.stl",
        lambda m: f"package://xarm_description/meshes/xarm6/collision/{m.group(1)}_vhacd.obj",
        text,
    )
    text = text.replace("package://", f"{xarm_dir}/")
    r, length = EFFECTOR_RADIUS, EFFECTOR_LENGTH
    colour = " ".join(str(c) for c in EFFECTOR_COLOUR)
    effector = f"""
  <link name="effector">
    <visual><origin xyz="0 0 0"/><geometry><cylinder radius="{r}" length="{length}"/></geometry>
      <material name="EffectorGrey"><color rgba="{colour}"/></material></visual>
    <collision><origin xyz="0 0 0"/><geometry><cylinder radius="{r}" length="{length}"/>
      </geometry></collision>
    <inertial><origin xyz="0 0 0"/><mass value="0.05"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="effector_joint" type="fixed">
    <parent link="link6"/><child link="effector"/><origin xyz="0 0 {length / 2}" rpy="0 0 0"/>
  </joint>
</robot>"""
    text = text.replace("</robot>", effector)
    folder = tempfile.mkdtemp(prefix="push_env_")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    path = Path(folder) / "xarm6_light.urdf"
    path.write_text(text)
    return path


def _load_backdrop(client: BulletClient) -> list[int]:
    """The static backdrop into a client: the dark board and a lighter floor, visual only."""
    cx, cy = (BOARD_X[0] + BOARD_X[1]) / 2, (BOARD_Y[0] + BOARD_Y[1]) / 2
    half = ((BOARD_X[1] - BOARD_X[0]) / 2 + 0.03, (BOARD_Y[1] - BOARD_Y[0]) / 2 + 0.03, 0.01)
    board = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=BOARD_COLOUR)
    floor = client.createVisualShape(
        pybullet.GEOM_BOX, halfExtents=(0.9, 0.9, 0.01), rgbaColor=FLOOR_COLOUR)
    return [
        client.createMultiBody(0, -1, board, basePosition=(cx, cy, -half[2])),
        client.createMultiBody(0, -1, floor, basePosition=(0.3, 0, -0.05)),
    ]


def _connect(mode: int) -> BulletClient:
    """A new PyBullet client, without the ``argv[0]=`` line each connection prints."""
    with quiet_fds():
        return BulletClient(connection_mode=mode)


# TinyRenderer leaves 1 - 6e-8 where nothing was drawn; every body in view lies far nearer.
_EMPTY_DEPTH = 0.9999
_BACKDROPS: dict[tuple[int, int], np.ndarray] = {}


def _backdrop(camera: Camera) -> np.ndarray:
    """The backdrop seen by a camera, ``[H, W, 3]`` uint8, rendered once per process."""
    key = (camera.height, camera.width)
    if key not in _BACKDROPS:
        client = _connect(pybullet.DIRECT)
        try:
            _load_backdrop(client)
            _, _, rgba, _, _ = client.getCameraImage(
                camera.width, camera.height, camera.view, camera.projection,
                renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK)
        finally:
            client.disconnect()
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)
        _BACKDROPS[key] = np.ascontiguousarray(rgba[..., :3])
    return _BACKDROPS[key]


@dataclass(frozen=True)
class Camera:
    """A fixed pinhole camera: PyBullet view and projection matrices for one image size."""

    height: int
    width: int
    view: tuple[float, ...]
    projection: tuple[float, ...]

    @classmethod
    def for_size(cls, image_size: tuple[int, int]) -> Camera:
        h, w = image_size
        orientation = np.array(pybullet.getMatrixFromQuaternion(
            pybullet.getQuaternionFromEuler(CAMERA_EULER))).reshape(3, 3)
        look = orientation @ np.array([0.0, 0.0, 1.0])
        up = orientation @ np.array([0.0, -1.0, 0.0])
        position = np.array(CAMERA_POSITION)
        view = pybullet.computeViewMatrix(position, position + look, up)
        fov = math.degrees(2 * math.atan(h / 2 / focal_length(image_size)))
        projection = pybullet.computeProjectionMatrixFOV(fov, w / h, 0.05, 3.0)
        return cls(h, w, tuple(view), tuple(projection))

    def _clip_from_world(self) -> np.ndarray:
        # PyBullet's matrices are OpenGL's, column-major
        view = np.asarray(self.view).reshape(4, 4).T
        return np.asarray(self.projection).reshape(4, 4).T @ view

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points ``[N, 3]`` -> where the frame shows them, ``[N, 2]`` (y, x) in [0, 1]
        of the frame (as slot_repr's mask moments: 0 the top or left edge, 1 the other)."""
        points = np.asarray(points, dtype=np.float64)
        clip = np.c_[points, np.ones(len(points))] @ self._clip_from_world().T
        ndc = clip[:, :2] / clip[:, 3:]
        return np.stack([(1 - ndc[:, 1]) / 2, (ndc[:, 0] + 1) / 2], axis=1)

    def board_from_image(self, height: float) -> np.ndarray:
        """The homography ``[3, 3]`` from a frame position (y, x, 1) in [0, 1] to the world
        (x, y, 1) (up to scale) of the point the camera sees there at ``height`` above the
        board: a fixed calibration, the same for every episode."""
        m = self._clip_from_world()[[0, 1, 3]]  # ndc x * w, ndc y * w, w
        ndc_from_board = np.c_[m[:, 0], m[:, 1], m[:, 2] * height + m[:, 3]]
        image_from_ndc = np.array([[0.0, -0.5, 0.5], [0.5, 0.0, 0.5], [0.0, 0.0, 1.0]])
        return np.linalg.inv(image_from_ndc @ ndc_from_board)


class Scene:
    """A BlockPush world in its own PyBullet client.

    Args:
        blocks: the blocks to load, in a fixed order that defines their ids.
        gui: open PyBullet's GUI instead of the headless DIRECT client.
    """

    def __init__(self, blocks: tuple[BlockSpec, ...], gui: bool = False):
        self.blocks = blocks
        if gui and not display_available():
            # PyBullet's GUI would end the whole process without an X server: refuse first.
            raise RuntimeError(
                "render_mode='human' opens PyBullet's GUI and needs a display, but DISPLAY is "
                "not set: use render_mode='rgb_array' on a headless machine")
        self.client = _connect(pybullet.GUI if gui else pybullet.DIRECT)
        self._gui = gui
        self.segmentation_names = segmentation_names([b.name for b in blocks])
        self.segmentation_ids = segmentation_ids(self.segmentation_names)
        self.reset_world()

    def reset_world(self) -> None:
        """Build the world anew in the same client: arm, board, rod and blocks, before each episode.

        Bullet keeps contact manifolds, solver warm-starts, sleep timers and broadphase history
        per body and world, and no PyBullet call clears them all (restoreState leaves some), so
        an episode that follows another would differ from the same seed in a new env. A world
        rebuilt after ``resetSimulation`` carries nothing over. It also frees every shape:
        removing and recreating bodies instead leaked about 115 KB a reset on BlockPush8
        (PyBullet frees neither the shapes of a removed body nor all of its own records),
        while a rebuilt world stays flat. A rebuild costs about 11 ms for 8 blocks.
        """
        c = self.client
        c.resetSimulation()
        c.setTimeStep(TIME_STEP)
        c.setGravity(0, 0, -9.81)
        # Sort the broadphase pairs, whose order otherwise depends on the history of the
        # AABB tree.
        c.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self._board_id = self._load_board()
        if self._gui:  # the GUI shows the bodies themselves, not our rendered frames
            _load_backdrop(c)
        self.arm_id = c.loadURDF(
            str(_light_arm_urdf()), useFixedBase=True,
            flags=pybullet.URDF_ENABLE_CACHED_GRAPHICS_SHAPES,
        )
        for link in range(-1, c.getNumJoints(self.arm_id)):
            if link != EFFECTOR_LINK:
                c.setCollisionFilterGroupMask(self.arm_id, link, 0, 0)
        c.setCollisionFilterPair(self.arm_id, self._board_id, EFFECTOR_LINK, -1, 0)
        # The arm is always driven: it never sleeps.
        c.changeDynamics(self.arm_id, -1,
                         activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        self._joint_lower, self._joint_upper = zip(
            *(c.getJointInfo(self.arm_id, j)[8:10] for j in ARM_JOINTS), strict=True)
        self.rod_id = self._load_rod()
        self.block_ids = tuple(self._load_block(spec) for spec in self.blocks)
        # Segmentation ids: 0 background (board, floor), 1..n blocks, then rod, effector, arm.
        self._seg_lut = self._segmentation_lookup()

    # ----------------------------------------------------------------------------- building
    def _load_board(self) -> int:
        # Collision: an infinite plane at z = 0 (plane-convex contacts are several times
        # cheaper than box-convex ones). The board's look lives in the cached background.
        c = self.client
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        # A body without a visual shape is drawn from its collision shape (and even a
        # transparent one fills the depth buffer), so give it a speck far out of view.
        speck = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=(1e-4,) * 3,
                                    visualFramePosition=(0, 0, -10))
        return c.createMultiBody(0, plane, speck, basePosition=(0, 0, 0))

    def _load_rod(self) -> int:
        c = self.client
        collision = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=ROD_HALF_EXTENTS)
        visual = c.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=ROD_HALF_EXTENTS, rgbaColor=ROD_COLOUR)
        # Mass 0: a static body, so neither the effector nor a block can move it.
        return c.createMultiBody(0, collision, visual, basePosition=(0.4, 0, ROD_HALF_EXTENTS[2]))

    def _load_block(self, spec: BlockSpec) -> int:
        c = self.client
        path = str(mesh_file(spec.shape))
        collision = c.createCollisionShape(pybullet.GEOM_MESH, fileName=path)
        visual = c.createVisualShape(pybullet.GEOM_MESH, fileName=path, rgbaColor=spec.rgba)
        block = c.createMultiBody(BLOCK_MASS, collision, visual, basePosition=(0, 0, 1))
        # Resting blocks may sleep (contacts with the board are most of a step's physics);
        # any contact with a moving body wakes them. They fall asleep on Bullet's own timer
        # (2 s at rest): forcing them to sleep at reset made replay by seed inexact.
        c.changeDynamics(block, -1, lateralFriction=BLOCK_FRICTION,
                         activationState=pybullet.ACTIVATION_STATE_ENABLE_SLEEPING)
        return block

    def _segmentation_lookup(self) -> dict[int, int]:
        """PyBullet body id -> segmentation id, for the bodies that are one object each."""
        ids = self.segmentation_ids
        lut = {body: ids[spec.name] for body, spec in zip(self.block_ids, self.blocks,
                                                           strict=True)}
        lut[self.rod_id] = ids["rod"]
        return lut

    # ----------------------------------------------------------------------------- state
    def set_pose(self, body: int, xy: np.ndarray, yaw: float, z: float) -> None:
        quat = self.client.getQuaternionFromEuler((0.0, 0.0, float(yaw)))
        self.client.resetBasePositionAndOrientation(body, (float(xy[0]), float(xy[1]), z), quat)
        self.client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))

    def place_blocks(self, xy: np.ndarray, yaw: np.ndarray) -> None:
        for block, p, a in zip(self.block_ids, xy, yaw, strict=True):
            self.set_pose(block, p, a, BLOCK_HEIGHT / 2 + 1e-4)

    def place_rod(self, xy: np.ndarray) -> None:
        self.set_pose(self.rod_id, xy, 0.0, ROD_HALF_EXTENTS[2])

    def _inverse_kinematics(self, xy: np.ndarray) -> list[float]:
        joints = self.client.calculateInverseKinematics(
            self.arm_id, LINK6, (float(xy[0]), float(xy[1]), EFFECTOR_Z), EFFECTOR_DOWN,
            lowerLimits=self._joint_lower, upperLimits=self._joint_upper,
            jointRanges=[u - lo for lo, u in zip(self._joint_lower, self._joint_upper,
                                                 strict=True)],
            restPoses=ARM_REST_POSE, maxNumIterations=50, residualThreshold=1e-5,
        )
        return list(joints)

    def teleport_effector(self, xy: np.ndarray) -> None:
        """Put the arm at rest with the effector over ``xy`` (a reset, not a motion)."""
        for j, q in zip(ARM_JOINTS, ARM_REST_POSE, strict=True):
            self.client.resetJointState(self.arm_id, j, q)
        for _ in range(4):  # IK from the current pose: a few rounds converge exactly
            joints = self._inverse_kinematics(xy)
            for j, q in zip(ARM_JOINTS, joints, strict=True):
                self.client.resetJointState(self.arm_id, j, q)
        self.drive_effector(xy)

    def drive_effector(self, xy: np.ndarray) -> None:
        """Command the joints (position control) toward the effector set-point ``xy``."""
        self.client.setJointMotorControlArray(
            self.arm_id, ARM_JOINTS, pybullet.POSITION_CONTROL,
            targetPositions=self._inverse_kinematics(xy), forces=ARM_FORCES,
        )

    def simulate(self, substeps: int = SUBSTEPS) -> None:
        for _ in range(substeps):
            self.client.stepSimulation()

    def effector_xy(self) -> np.ndarray:
        return np.array(self.client.getLinkState(self.arm_id, EFFECTOR_LINK)[0][:2])

    def rod_xy(self) -> np.ndarray:
        return np.array(self.client.getBasePositionAndOrientation(self.rod_id)[0][:2])

    def block_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every block's xy ``[n, 2]`` and yaw ``[n]`` in the robot base frame."""
        xy = np.empty((len(self.block_ids), 2))
        yaw = np.empty(len(self.block_ids))
        for i, block in enumerate(self.block_ids):
            pos, quat = self.client.getBasePositionAndOrientation(block)
            xy[i] = pos[:2]
            yaw[i] = self.client.getEulerFromQuaternion(quat)[2]
        return xy, yaw

    # ----------------------------------------------------------------------------- camera
    def render(self, camera: Camera, segmentation: bool = False
               ) -> tuple[np.ndarray, np.ndarray | None]:
        """One frame: RGB ``[H, W, 3]`` uint8 and, if asked, segmentation ids ``[H, W]``.

        TinyRenderer's cost grows with the pixels that triangles cover, and the board and floor
        cover most of the frame. They never move, never occlude anything and cast no shadow,
        so they are rendered once per camera (:func:`_backdrop`) and only the pixels that the
        moving bodies cover are drawn each step. The result equals a frame of the whole scene
        (:meth:`render_reference`; a test checks it pixel for pixel).
        """
        rgb, depth, seg = self._camera_image(camera, segmentation)
        drawn = depth < _EMPTY_DEPTH
        rgb = np.where(drawn[..., None], rgb, _backdrop(camera))
        ids = None if seg is None else self._segmentation_ids(seg)
        return rgb, ids

    def render_reference(self, camera: Camera) -> np.ndarray:
        """A frame of the whole scene, board and floor included, in one TinyRenderer call."""
        backdrop = _load_backdrop(self.client)
        try:
            return self._camera_image(camera, False)[0]
        finally:
            for body in backdrop:
                self.client.removeBody(body)

    def _camera_image(self, camera: Camera, segmentation: bool
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        flags = (pybullet.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation
                 else pybullet.ER_NO_SEGMENTATION_MASK)
        _, _, rgba, depth, seg = self.client.getCameraImage(
            camera.width, camera.height, camera.view, camera.projection,
            renderer=pybullet.ER_TINY_RENDERER, flags=flags,
        )
        shape = (camera.height, camera.width)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3]
        depth = np.asarray(depth, dtype=np.float32).reshape(shape)
        return rgb, depth, (np.asarray(seg).reshape(shape) if segmentation else None)

    def _segmentation_ids(self, raw: np.ndarray) -> np.ndarray:
        raw = raw.astype(np.int64)  # [H, W]: body id + ((link + 1) << 24), -1 for nothing
        body = np.where(raw >= 0, raw & ((1 << 24) - 1), -1)
        link = np.where(raw >= 0, (raw >> 24) - 1, -2)
        ids = np.zeros(raw.shape, dtype=np.int32)
        for uid, sid in self._seg_lut.items():
            ids[body == uid] = sid
        on_arm = body == self.arm_id
        ids[on_arm & (link == EFFECTOR_LINK)] = self.segmentation_ids["effector"]
        ids[on_arm & (link != EFFECTOR_LINK)] = self.segmentation_ids["arm"]
        return ids

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None
