"""Object library: pybullet_data's random_urdfs and user meshes as convex pieces.

Every object becomes a `SimObject`: a tuple of convex hulls (vertices, faces) in a body frame
centred at the object's centre of mass, plus its mass. MJX collides mesh pieces as convex hulls
and is fast only for small hulls (MJX's documentation: keep them under ~32 vertices), so each
piece is re-hulled and, if it has more than `max_hull_vertices` vertices, reduced by greedy
farthest-point selection (keep the vertices that add most to the hull; the volume kept is
recorded in `notes`). Objects with more than `max_pieces` (default 8) pieces are merged
greedily, always merging the neighbouring pair whose joint hull adds the least volume, because
every piece costs MJX a full set of contact slots every step and its compile time grows with the
piece count. An object whose mesh holds non-finite vertices is skipped. How the random_urdfs set
fares under these defaults (pieces per object, hull sizes, volume kept) is in docs/simulator.md,
"The object set".
"""

from __future__ import annotations

import hashlib
import math
import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np
import trimesh
from scipy import spatial

from gg.checks import as_float, as_int
from gg.sim.types import SimObject
from gg.types import GGError

RANDOM_URDFS_MASS = 0.1  # kg, every random_urdfs URDF
DEFAULT_MASS = 0.1  # kg, user meshes without mass or density
MESH_SUFFIXES = (".obj", ".stl", ".ply")


def _random_urdfs_dir() -> str:
    import pybullet_data  # pylint: disable=import-outside-toplevel

    return os.path.join(pybullet_data.getDataPath(), "random_urdfs")


def random_urdfs_paths(split: str) -> list[str]:
    """URDF paths of pybullet_data/random_urdfs for `split` ("train", "test" or "all").

    The split is pybullet's grasping-env one: folders whose name ends in 0 are test (100),
    the rest train (900). Sorted by folder name.
    """
    if split not in ("train", "test", "all"):
        raise GGError(f"split must be 'train', 'test' or 'all', got {split!r}")
    root = _random_urdfs_dir()
    names = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))
    if split == "test":
        names = [n for n in names if n.endswith("0")]
    elif split == "train":
        names = [n for n in names if not n.endswith("0")]
    return [os.path.join(root, n, f"{n}.urdf") for n in names]


def is_validation_object(name: str) -> bool:
    """Validation objects of the train split: folders whose number ends in 5 (90 of the 900).

    Training holds them out, and defaults (epochs, inference settings) are chosen on them, so
    that the test split (folders ending in 0) is measured once. `name`: an object's name
    ("random_urdfs/125") or folder path.
    """
    return name.rstrip("/").split("/")[-1].endswith("5")


def parse_obj_groups(path: str) -> list[np.ndarray]:
    """The vertices of each `o`/`g` group of a Wavefront OBJ, in file units.

    Returns a list of (V, 3) float64 arrays, one per group with vertices (random_urdfs stores
    one convex piece per `o` group). Vertices before the first group form their own group.
    """
    groups: list[list[list[float]]] = [[]]
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith(("o ", "g ")):
                if groups[-1]:
                    groups.append([])
            elif line.startswith("v "):
                groups[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(g, np.float64) for g in groups if g]


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(points, qhull_options="QbB Pp QJ")


def reduce_hull(points: np.ndarray, max_vertices: int) -> tuple[trimesh.Trimesh, float]:
    """Convex hull of `points` with at most `max_vertices` vertices.

    Greedy farthest-point selection (as Quickhull grows a hull): start from the extreme points
    along the axes, then repeatedly add the vertex farthest outside the current hull.

    Args:
        points: (N, 3) metres.
        max_vertices: >= 4.

    Returns:
        (hull mesh, volume of the reduced hull / volume of the full hull).
    """
    full = _hull(points)
    if len(full.vertices) <= max_vertices:
        return full, 1.0
    verts = np.asarray(full.vertices)
    chosen = list(dict.fromkeys(np.concatenate([verts.argmin(0), verts.argmax(0)]).tolist()))
    chosen = chosen[:max_vertices]
    while len(chosen) < max_vertices:
        try:
            eq = spatial.ConvexHull(verts[chosen]).equations
        except spatial.QhullError:  # degenerate start (coplanar extremes): add the farthest point
            d = np.linalg.norm(verts[:, None] - verts[chosen][None], axis=-1).min(1)
            chosen.append(int(d.argmax()))
            continue
        outside = (verts @ eq[:, :3].T + eq[:, 3]).max(1)
        outside[chosen] = -np.inf
        best = int(outside.argmax())
        if outside[best] <= 1e-9:
            break
        chosen.append(best)
    reduced = _hull(verts[chosen])
    return reduced, float(reduced.volume / max(full.volume, 1e-18))


def _merge_pieces(hulls: list[np.ndarray], max_pieces: int) -> list[np.ndarray]:
    """Merges neighbouring pieces (vertex sets) until at most `max_pieces` remain."""
    pieces = {i: np.asarray(_hull(h).vertices) for i, h in enumerate(hulls)}
    vol = {i: _hull(v).volume for i, v in pieces.items()}
    cost_cache: dict = {}
    next_id = len(hulls)
    while len(pieces) > max_pieces:
        ids = list(pieces)
        cent = np.stack([pieces[i].mean(0) for i in ids])
        d = np.linalg.norm(cent[:, None] - cent[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        best, best_cost = None, np.inf
        for a in range(len(ids)):
            for b in np.argsort(d[a])[: min(4, len(ids) - 1)]:
                key = (min(ids[a], ids[int(b)]), max(ids[a], ids[int(b)]))
                if key not in cost_cache:
                    merged = np.concatenate([pieces[key[0]], pieces[key[1]]])
                    h = _hull(merged)
                    cost_cache[key] = (h.volume - vol[key[0]] - vol[key[1]], np.asarray(h.vertices), h.volume)
                if cost_cache[key][0] < best_cost:
                    best, best_cost = key, cost_cache[key][0]
        _, verts, v = cost_cache[best]
        for k in best:
            del pieces[k], vol[k]
        pieces[next_id], vol[next_id] = verts, v
        next_id += 1
    return list(pieces.values())


def mesh_hash(pieces: Sequence[tuple[np.ndarray, np.ndarray]]) -> str:
    """sha256 hex of the pieces' float32 vertices and int32 faces, in order."""
    h = hashlib.sha256()
    for v, f in pieces:
        h.update(np.ascontiguousarray(v, np.float32).tobytes())
        h.update(np.ascontiguousarray(f, np.int32).tobytes())
    return h.hexdigest()


def make_object(
    name: str,
    piece_points: Sequence[np.ndarray],
    mass: float,
    *,
    source: str = "",
    max_hull_vertices: int = 32,
    max_pieces: int = 8,
    notes: Sequence[str] = (),
) -> SimObject:
    """Builds a SimObject from the point sets of its convex pieces.

    Each point set is replaced by its convex hull (reduced to `max_hull_vertices`), pieces
    beyond `max_pieces` are merged, and the result is recentred at the centre of mass of the
    union of pieces (uniform density, overlaps counted twice).

    Args:
        name: object name.
        piece_points: sequence of (N_i, 3) arrays, metres, any frame.
        mass: kg, > 0.
        source: file it came from.
        max_hull_vertices: vertex cap per hull (MJX guidance: <= 32).
        max_pieces: piece cap per object.
        notes: notes to carry over.

    Returns:
        SimObject with float32 vertices relative to the centre of mass.
    """
    try:
        m = float(mass)
    except (TypeError, ValueError):
        m = math.nan
    if not (math.isfinite(m) and m > 0):
        raise GGError(f"object {name}: mass must be a finite number > 0 kg, got {mass!r}")
    notes = list(notes)
    pts = [np.asarray(p, np.float64) for p in piece_points]
    bad = [i for i, p in enumerate(pts) if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all()]
    if bad:
        notes.append(f"dropped {len(bad)} pieces with non-finite vertices")
        pts = [p for i, p in enumerate(pts) if i not in bad]
    good = []
    for p in pts:
        if len(p) >= 4 and np.linalg.matrix_rank(p - p.mean(0), tol=1e-7) == 3:
            good.append(p)
    if len(good) < len(pts):
        notes.append(f"dropped {len(pts) - len(good)} flat or degenerate pieces")
    if not good:
        raise GGError(f"object {name}: no valid convex piece (empty, flat or NaN mesh)")
    if len(good) > max_pieces:
        notes.append(f"merged {len(good)} pieces into {max_pieces}")
        good = _merge_pieces(good, max_pieces)
    hulls, ratios = [], []
    for p in good:
        h, r = reduce_hull(p, max_hull_vertices)
        hulls.append(h)
        ratios.append(r)
    n_reduced = sum(r < 1.0 for r in ratios)
    if n_reduced:
        notes.append(
            f"reduced {n_reduced}/{len(hulls)} hulls to <= {max_hull_vertices} vertices "
            f"(min volume kept {min(ratios):.3f})"
        )
    volumes = np.array([h.volume for h in hulls])
    com = (np.stack([h.center_mass for h in hulls]) * volumes[:, None]).sum(0) / volumes.sum()
    pieces = tuple(
        (np.asarray(h.vertices - com, np.float32), np.asarray(h.faces, np.int32)) for h in hulls
    )
    return SimObject(
        name=name,
        pieces=pieces,
        mass=float(mass),
        source=source,
        mesh_hash=mesh_hash(pieces),
        notes="; ".join(notes),
    )


def make_box(half_extents=(0.025, 0.02, 0.03), mass: float = 0.1, name: str = "box") -> SimObject:
    """A single-piece box object (8-vertex hull), half extents in metres."""
    h = np.asarray(half_extents, np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    return make_object(name, [corners], mass, source="make_box")


def _load_urdf(path: str, **kw) -> SimObject:
    root = ET.parse(path).getroot()
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None:
        mesh = root.find(".//visual/geometry/mesh")
    if mesh is None:
        raise GGError(f"{path}: URDF has no mesh geometry; give its collision or visual geometry a <mesh filename=...>")
    scale = np.array([float(s) for s in mesh.get("scale", "1 1 1").split()])
    mass_el = root.find(".//inertial/mass")
    mass = float(mass_el.get("value")) if mass_el is not None else RANDOM_URDFS_MASS
    mesh_path = os.path.join(os.path.dirname(path), mesh.get("filename"))
    if not os.path.exists(mesh_path):
        raise GGError(f"{path}: mesh file {mesh_path} missing; fix the mesh filename (relative to the URDF's folder)")
    if mesh_path.lower().endswith(".obj"):
        groups = [g * scale for g in parse_obj_groups(mesh_path)]
    else:
        m = trimesh.load(mesh_path, force="mesh")
        groups = [np.asarray(m.vertices) * scale]
    parent = os.path.basename(os.path.dirname(path))
    name = f"random_urdfs/{parent}" if "random_urdfs" in path else os.path.splitext(os.path.basename(path))[0]
    return make_object(name, groups, mass, source=path, **kw)


def _load_mesh(path: str, *, mass, density, scale, coacd_threshold, **kw) -> SimObject:
    mesh = trimesh.load(path, force="mesh")
    if scale != 1.0:
        mesh.apply_scale(scale)
    if len(mesh.vertices) < 4:
        raise GGError(f"{path}: mesh has fewer than 4 vertices; an object needs a 3-D mesh (check the file's "
                      "format and contents)")
    notes = []
    if mesh.is_convex:
        groups = [np.asarray(mesh.vertices)]
    else:
        import coacd  # pylint: disable=import-outside-toplevel

        coacd.set_log_level("error")
        parts = coacd.run_coacd(
            coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
            threshold=coacd_threshold,
            max_convex_hull=kw.get("max_pieces", 16),
            max_ch_vertex=kw.get("max_hull_vertices", 32),
            seed=0,
        )
        groups = [np.asarray(v) for v, _ in parts]
        notes.append(f"coacd: {len(groups)} pieces (threshold {coacd_threshold})")
        if mesh.is_volume:
            hull_vol = sum(_hull(g).volume for g in groups)
            ratio = hull_vol / mesh.volume
            notes.append(f"hull volume / mesh volume = {ratio:.3f}")
            if not 0.8 <= ratio <= 1.5:
                warnings.warn(f"{path}: convex decomposition volume ratio {ratio:.2f}")
    if mass is None:
        mass = density * mesh.volume if density is not None and mesh.is_volume else DEFAULT_MASS
        if density is not None and not mesh.is_volume:
            notes.append("mesh not watertight: density ignored, default mass used")
    name = os.path.splitext(os.path.basename(path))[0]
    return make_object(name, groups, mass, source=path, notes=notes, **kw)


def load_objects(
    split_or_paths: str | Sequence[str],
    *,
    indices: Sequence[int] | None = None,
    max_objects: int | None = None,
    max_hull_vertices: int = 32,
    max_pieces: int = 8,
    mass: float | None = None,
    density: float | None = None,
    scale: float = 1.0,
    coacd_threshold: float = 0.05,
) -> list[SimObject]:
    """Loads the object library or user meshes as convex-piece SimObjects.

    Args:
        split_or_paths: "train" (random_urdfs folders not ending in 0, 900 objects), "test"
            (ending in 0, 100), "all", or a list of .urdf / .obj / .stl / .ply paths. URDFs use
            their mesh scale and mass; mesh files are in metres (times `scale`), decomposed
            with coacd when not convex.
        indices: optional positions in the split's sorted list to load.
        max_objects: optional cap on the number loaded (after `indices`).
        max_hull_vertices: vertex cap per convex piece.
        max_pieces: piece cap per object (extra pieces are merged).
        mass: kg for user meshes (default: density × volume, else 0.1 kg).
        density: kg/m³ for user meshes.
        scale: multiplies user mesh coordinates.
        coacd_threshold: coacd concavity threshold.

    Returns:
        list of SimObject. When several files are named, each file that cannot be read or whose
        mesh is unusable (random_urdfs/168: NaN vertices; broken XML, numbers or meshes) is
        skipped with a warning naming its problem.

    Raises:
        GGError: bad arguments, a missing file, a single named file that cannot be loaded, or
            no loadable file at all.
    """
    paths = _object_paths(split_or_paths, indices, max_objects)
    _check_load_settings(max_hull_vertices, max_pieces, mass, density, scale, coacd_threshold)
    kw = dict(max_hull_vertices=max_hull_vertices, max_pieces=max_pieces)
    out, skipped = [], []
    for p in paths:
        if not os.path.exists(p):
            raise GGError(f"object file {p} missing; check the path")
        try:
            out.append(_load_one(p, mass=mass, density=density, scale=scale, coacd_threshold=coacd_threshold, **kw))
        except GGError as e:
            if len(paths) == 1:
                raise
            warnings.warn(f"skipping {p}: {e}")
            skipped.append(p)
    if not out:
        raise GGError(f"none of the {len(paths)} object files could be loaded (first: {skipped[0]}); "
                      "see the warnings for each file's problem")
    return out


def _load_one(path: str, *, mass, density, scale, coacd_threshold, **kw) -> SimObject:
    """One file as a SimObject; every reader error (trimesh, XML, numbers, coacd) becomes a GGError."""
    try:
        if path.lower().endswith(".urdf"):
            return _load_urdf(path, **kw)
        return _load_mesh(path, mass=mass, density=density, scale=scale, coacd_threshold=coacd_threshold, **kw)
    except GGError:
        raise
    except Exception as e:  # noqa: BLE001 - trimesh, etree, numpy, scipy and coacd raise many types
        detail = " ".join(str(e).split())[:200]
        raise GGError(f"{path}: cannot load this object file ({type(e).__name__}: {detail}); fix or "
                      f"re-export the file (.urdf with a mesh, or a {', '.join(MESH_SUFFIXES)} mesh)") from None


def _object_paths(split_or_paths, indices, max_objects) -> list[str]:
    """The file list a `load_objects` call names, after `indices` and `max_objects`."""
    if isinstance(split_or_paths, (str, os.PathLike)):
        s = os.fspath(split_or_paths)
        paths = random_urdfs_paths(s) if s in ("train", "test", "all") else [s]
    else:
        try:
            paths = [os.fspath(p) for p in split_or_paths]
        except TypeError:
            raise GGError("split_or_paths must be 'train', 'test', 'all' or a list of file paths, got "
                          f"{type(split_or_paths).__name__}") from None
    if indices is not None:
        try:
            idx = [as_int("object index", i) for i in indices]
        except TypeError:
            raise GGError(f"indices must be a sequence of integers, got {type(indices).__name__}") from None
        bad = [i for i in idx if not -len(paths) <= i < len(paths)]
        if bad:
            raise GGError(f"object index {bad[0]} out of range (0..{len(paths) - 1}, or negative from the end)")
        paths = [paths[i] for i in idx]
    if max_objects is not None:
        paths = paths[:as_int("max_objects", max_objects, lo=0)]
    if not paths:
        raise GGError("no objects to load (empty path list); pass a split name or at least one file")
    return paths


def _check_load_settings(max_hull_vertices, max_pieces, mass, density, scale, coacd_threshold) -> None:
    as_int("max_hull_vertices", max_hull_vertices, lo=4, hi=4096)
    as_int("max_pieces", max_pieces, lo=1, hi=4096)
    if mass is not None and as_float("mass (kg)", mass) <= 0:
        raise GGError(f"mass must be > 0 kg, got {mass}")
    if density is not None and as_float("density (kg/m^3)", density) <= 0:
        raise GGError(f"density must be > 0 kg/m^3, got {density}")
    if as_float("scale", scale) <= 0:
        raise GGError(f"scale must be > 0, got {scale}")
    if not 0 < as_float("coacd_threshold", coacd_threshold) <= 1:
        raise GGError(f"coacd_threshold must be in (0, 1], got {coacd_threshold}")
