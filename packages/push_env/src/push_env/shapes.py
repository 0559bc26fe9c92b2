"""Block geometry: the four prism shapes, their convex parts and colours.

Each block is a vertical prism (3.81 cm tall, as in language-table) whose top-view outline is
split into convex polygons. The polygons are extruded and written to one Wavefront OBJ file
per shape, one ``o`` group per part, which PyBullet loads as a compound of convex hulls: a star
or a moon then collides like its real, concave outline rather than like its hull.

Outlines are centred on their area centroid, so a block's base position is its centre.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BLOCK_HEIGHT = 0.0381  # m
BLOCK_MASS = 0.01  # kg
BLOCK_FRICTION = 0.5

COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (1.0, 0.4, 0.4, 1.0),
    "blue": (0.4, 0.4, 1.0, 1.0),
    "green": (0.4, 1.0, 0.4, 1.0),
    "yellow": (1.0, 1.0, 0.4, 1.0),
}
ROD_COLOUR = (1.0, 0.4, 1.0, 1.0)  # purple

SHAPES = ("moon", "cube", "star", "pentagon")


@dataclass(frozen=True)
class BlockSpec:
    """One block of a scene: a colour and a shape, named ``"<colour>_<shape>"``."""

    colour: str
    shape: str

    @property
    def name(self) -> str:
        return f"{self.colour}_{self.shape}"

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return COLOURS[self.colour]

    @classmethod
    def from_name(cls, name: str) -> BlockSpec:
        colour, _, shape = name.partition("_")
        if colour not in COLOURS or shape not in SHAPES:
            raise ValueError(
                f"unknown block name {name!r}: expected '<colour>_<shape>' with colour in "
                f"{sorted(COLOURS)} and shape in {list(SHAPES)}"
            )
        return cls(colour, shape)


def _regular_polygon(n: int, radius: float, phase: float = np.pi / 2) -> np.ndarray:
    angles = phase + 2 * np.pi * np.arange(n) / n
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _cube_parts() -> list[np.ndarray]:
    h = 0.02  # 4 cm side
    return [np.array([[-h, -h], [h, -h], [h, h], [-h, h]])]


def _pentagon_parts() -> list[np.ndarray]:
    return [_regular_polygon(5, 0.025)]  # 4.76 cm across the points


def _star_parts() -> list[np.ndarray]:
    # Five convex kites (centre, inner corner, tip, inner corner), 5.4 cm across the tips:
    # the fewest parts that keep the concave outline, since each part costs contact time.
    outer = _regular_polygon(5, 0.027)
    inner = _regular_polygon(5, 0.0115, phase=np.pi / 2 - np.pi / 5)
    return [np.stack([np.zeros(2), inner[i], outer[i], inner[(i + 1) % 5]]) for i in range(5)]


def _moon_parts(n_parts: int = 5) -> list[np.ndarray]:
    # A crescent: a disk of radius R minus a disk of radius r centred at (d, 0), horns at +-y.
    big_r, small_r, d = 0.025, 0.022, 0.015
    horn_x = (big_r**2 - small_r**2 + d**2) / (2 * d)
    horn_y = np.sqrt(big_r**2 - horn_x**2)
    outer_angle = np.arctan2(horn_y, horn_x)
    inner_angle = np.arctan2(horn_y, horn_x - d)
    t = np.linspace(0.0, 1.0, n_parts + 1)
    a_out = outer_angle + t * (2 * np.pi - 2 * outer_angle)
    a_in = inner_angle + t * (2 * np.pi - 2 * inner_angle)
    outer = big_r * np.stack([np.cos(a_out), np.sin(a_out)], axis=1)
    inner = np.stack([d + small_r * np.cos(a_in), small_r * np.sin(a_in)], axis=1)
    parts = []
    for i in range(n_parts):
        quad = np.stack([outer[i], outer[i + 1], inner[i + 1], inner[i]])
        # The first and last quads have coincident horn points: keep them as triangles.
        keep = np.ones(4, dtype=bool)
        if i == 0:
            keep[3] = False
        if i == n_parts - 1:
            keep[2] = False
        parts.append(quad[keep])
    return parts


_PART_BUILDERS = {
    "moon": _moon_parts,
    "cube": _cube_parts,
    "star": _star_parts,
    "pentagon": _pentagon_parts,
}


def _polygon_area_centroid(poly: np.ndarray) -> tuple[float, np.ndarray]:
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    centroid = np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area)
    return area, centroid


def _counter_clockwise(poly: np.ndarray) -> np.ndarray:
    area, _ = _polygon_area_centroid(poly)
    return poly if area > 0 else poly[::-1]


def convex_parts(shape: str) -> list[np.ndarray]:
    """Top-view convex parts of a shape, counter-clockwise, centred on the area centroid.

    Returns:
        A list of ``[N_i, 2]`` arrays of vertices in metres.
    """
    if shape not in _PART_BUILDERS:
        raise ValueError(f"unknown shape {shape!r}: expected one of {list(SHAPES)}")
    parts = [_counter_clockwise(p) for p in _PART_BUILDERS[shape]()]
    areas_centroids = [_polygon_area_centroid(p) for p in parts]
    total = sum(a for a, _ in areas_centroids)
    centre = sum(a * c for a, c in areas_centroids) / total
    return [p - centre for p in parts]


def footprint_radius(shape: str) -> float:
    """Distance from the centre to the farthest vertex: a bound for overlap checks."""
    return float(max(np.linalg.norm(p, axis=1).max() for p in convex_parts(shape)))


def _prism_obj(parts: list[np.ndarray], height: float) -> str:
    """An OBJ text with one group per convex part, extruded from z=-h/2 to z=+h/2."""
    lines = [f"# push_env block: {len(parts)} convex parts"]
    n_vertices = 0
    n_normals = 0
    for k, poly in enumerate(parts):
        n = len(poly)
        lines.append(f"o part{k}")
        for z in (-height / 2, height / 2):
            lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y in poly)
        bottom = [n_vertices + i + 1 for i in range(n)]
        top = [n_vertices + n + i + 1 for i in range(n)]
        lines.append("vn 0 0 -1")
        lines.append("vn 0 0 1")
        down, up = n_normals + 1, n_normals + 2
        n_normals += 2
        for i in range(1, n - 1):
            lines.append(f"f {bottom[0]}//{down} {bottom[i + 1]}//{down} {bottom[i]}//{down}")
            lines.append(f"f {top[0]}//{up} {top[i]}//{up} {top[i + 1]}//{up}")
        for i in range(n):
            j = (i + 1) % n
            edge = poly[j] - poly[i]
            normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
            lines.append(f"vn {normal[0]:.6f} {normal[1]:.6f} 0")
            n_normals += 1
            s = n_normals
            lines.append(f"f {bottom[i]}//{s} {bottom[j]}//{s} {top[j]}//{s}")
            lines.append(f"f {bottom[i]}//{s} {top[j]}//{s} {top[i]}//{s}")
        n_vertices += 2 * n
    return "\n".join(lines) + "\n"


def mesh_file(shape: str) -> Path:
    """Path of the OBJ file for a shape, written once to a content-addressed cache.

    The file is generated from :func:`convex_parts`, so the geometry has one source. Writing
    goes through a temporary file and an atomic rename, so parallel workers never read a
    half-written mesh.
    """
    text = _prism_obj(convex_parts(shape), BLOCK_HEIGHT)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    cache = Path(tempfile.gettempdir()) / "push_env_meshes"
    path = cache / f"{shape}-{digest}.obj"
    if not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
