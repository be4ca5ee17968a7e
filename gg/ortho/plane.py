"""Table plane by RANSAC with a PCA refit (thesis §4.3.1).

All hypotheses are scored in parallel over a fixed-size random sample of the valid points, so
the fit has static shapes and jits; the refit uses every valid point.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gg.geometry import dot_rows, normalize
from gg.types import PRNGKey

CAMERA_AIM = (0.0, 0.0, 1.0)  # the optical axis in the (OpenCV) camera frame


class Plane(NamedTuple):
    """A fitted plane in the camera frame.

    normal: (3,) unit normal, oriented "up": towards the camera, normal · aim < 0.
    centroid: (3,) metres, centroid of the inliers (a point on the plane).
    n_inliers: () int32, points within `threshold` of the refit plane.
    found: () bool, n_inliers >= min_inliers and the fit is not degenerate.
    """

    normal: jax.Array
    centroid: jax.Array
    n_inliers: jax.Array
    found: jax.Array


def weighted_pca(points: jax.Array, weight: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Mean (D,), eigenvalues (D,) ascending and eigenvectors (D, D) (columns) of weighted points (N, D)."""
    wsum = jnp.maximum(jnp.sum(weight), 1e-12)
    mean = jnp.sum(points * weight[:, None], axis=0) / wsum
    d = (points - mean) * jnp.sqrt(weight)[:, None]
    # one reduction per entry: XLA's CPU dot runs d.T @ d over many rows slowly and, in one running
    # float32 sum, loses digits; these round alike jitted alone and under vmap (a batch = its scenes)
    k = points.shape[1]
    cov = jnp.stack([jnp.stack([jnp.sum(d[:, i] * d[:, j]) for j in range(k)]) for i in range(k)]) / wsum
    evals, evecs = jnp.linalg.eigh(cov)
    return mean, evals, evecs


def _sample_valid(key: PRNGKey, valid: jax.Array, n: int) -> jax.Array:
    w = valid.astype(jnp.float32)
    total = jnp.sum(w)
    p = jnp.where(total > 0, w / jnp.maximum(total, 1.0), 1.0 / w.shape[0])
    return jax.random.choice(key, w.shape[0], (n,), replace=True, p=p)


def _refit(points: jax.Array, valid: jax.Array, normal: jax.Array, point: jax.Array, threshold: float):
    dist = jnp.abs(dot_rows(points - point, normal[:, None])[:, 0])
    inlier = valid & (dist < threshold)
    mean, _, evecs = weighted_pca(points, inlier.astype(points.dtype))
    return evecs[:, 0], mean, jnp.sum(inlier).astype(jnp.int32)


def fit_plane(key: PRNGKey, points: jax.Array, valid: jax.Array, *, threshold: float = 0.02,
              n_hypotheses: int = 256, n_eval: int = 4096, min_inliers: int = 500,
              min_fraction: float = 0.1) -> Plane:
    """RANSAC plane of a point cloud, refit by PCA, normal oriented towards the camera.

    Each of `n_hypotheses` hypotheses is the plane through 3 random valid points; its score is
    the number of inliers (distance < `threshold`) among `n_eval` random valid points (a fixed
    sample keeps the cost O(n_hypotheses · n_eval), independent of the image size). The best
    plane is refit by PCA on all its inliers (normal = eigenvector of the smallest eigenvalue),
    and refit once more on the inliers of that refit (a 3-point hypothesis is tilted by noise;
    its inlier band can cut off the far table). The sign rule of the thesis makes the normal point
    "up": its cosine with the camera aim vector (0, 0, 1) is negative.

    Args:
      key: PRNG key; the same key gives the same plane.
      points: (N, 3) float32, metres, camera frame.
      valid: (N,) bool, the points to use.
      threshold: inlier distance, metres (thesis: 0.02).
      n_hypotheses, n_eval: static sizes of the search.
      min_inliers: fewer inliers than this after the refit -> `found` is False.
      min_fraction: the same for the fraction of valid points that are inliers (a cloud without a
        plane still has a few percent of its points in any 2 cm slab).

    Returns:
      Plane, in the camera frame.
    """
    k_sample, k_hyp = jax.random.split(key)
    sample = points[_sample_valid(k_sample, valid, n_eval)]  # (n_eval, 3)
    tri = sample[jax.random.randint(k_hyp, (n_hypotheses, 3), 0, n_eval)]  # (n_hyp, 3, 3)
    cross = jnp.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = jnp.linalg.norm(cross, axis=-1)
    normals = cross / jnp.maximum(area2, 1e-12)[:, None]
    # distance of every sample to every hypothesis, (n_eval, n_hyp): n·s - n·t0, without the
    # (n_hyp, n_eval, 3) differences
    dist = jnp.abs(dot_rows(sample, normals.T) - jnp.sum(normals * tri[:, 0], axis=1)).T
    score = jnp.sum(dist < threshold, axis=1)
    score = jnp.where(area2 > 1e-9, score, -1)  # repeated or collinear samples
    best = jnp.argmax(score)

    normal, centroid, _ = _refit(points, valid, normals[best], tri[best, 0], threshold)
    normal, centroid, n_in = _refit(points, valid, normal, centroid, threshold)
    aim = jnp.asarray(CAMERA_AIM, points.dtype)
    normal = jnp.where(normal @ aim > 0, -normal, normal)
    normal = normalize(normal)
    n_valid = jnp.sum(valid)
    found = (n_in >= min_inliers) & (n_in >= min_fraction * n_valid) & (score[best] >= 3) & \
        jnp.all(jnp.isfinite(normal))
    return Plane(normal=normal, centroid=centroid, n_inliers=n_in, found=found)
