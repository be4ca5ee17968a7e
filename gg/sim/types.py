"""Data types shared by the simulator's parts (objects, scenes, cameras, trials)."""

from __future__ import annotations

import dataclasses

import numpy as np

from gg.types import Grasp6D  # noqa: F401  (the simulator's grasp type, re-exported)


@dataclasses.dataclass(frozen=True)
class SimObject:
    """A rigid object made of convex pieces, in its body frame (metres).

    name: e.g. "random_urdfs/120" or a user mesh's file stem.
    pieces: tuple of (vertices (V, 3) float32 metres, faces (F, 3) int32), one per convex
        piece, vertices relative to the body origin (the pieces' common centre of mass).
    mass: kg.
    source: path of the file it came from.
    mesh_hash: sha256 hex of the vertex/face data (provenance in stored scenes).
    notes: what loading did to the mesh (hulls recomputed, decimated, decomposed ...).
    """

    name: str
    pieces: tuple[tuple[np.ndarray, np.ndarray], ...]
    mass: float
    source: str = ""
    mesh_hash: str = ""
    notes: str = ""

    @property
    def extent(self) -> float:
        """Largest axis-aligned extent of the object in its body frame, metres."""
        v = np.concatenate([p[0] for p in self.pieces])
        return float((v.max(0) - v.min(0)).max())


@dataclasses.dataclass
class Scenes:
    """S stable scenes, each one object resting on the ground plane z = 0 (world frame, metres).

    objects: the object library the scenes index into.
    object_index: (S,) int, index into `objects`.
    position: (S, 3) float, body-origin position in the world, metres.
    quaternion: (S, 4) float, body orientation, (w, x, y, z).
    seed: (S,) int, the seed each scene was dropped with.
    settings: the generation settings (drop height rule, timestep, thresholds ...).
    depth: optional {camera_name: (S, H, W) float32 metres} rendered depth images.
    """

    objects: list[SimObject]
    object_index: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    seed: np.ndarray
    settings: dict = dataclasses.field(default_factory=dict)
    depth: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.object_index))

    def take(self, index) -> "Scenes":
        """The scenes at `index` ((K,) ints, repeats allowed), same library and settings."""
        index = np.asarray(index)
        return Scenes(self.objects, np.asarray(self.object_index)[index], np.asarray(self.position)[index],
                      np.asarray(self.quaternion)[index], np.asarray(self.seed)[index], self.settings,
                      {k: np.asarray(v)[index] for k, v in self.depth.items()})
