"""gg.nets.tta: the eight-fold test-time augmentation is exactly equivariant and reads angles right."""

import jax
import numpy as np
import pytest

from gg.nets import get_arch, init
from gg.nets.postprocess import predict_grasp, predict_maps
from gg.nets.tta import _forward, _inverse, dihedral_mean, to_input_frame
from gg.types import GGError

ARCH = get_arch("ggcnn")


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("turns", [0, 1, 2, 3])
def test_dihedral_mean_is_equivariant(flip, turns):
    params = init(jax.random.key(1), ARCH)
    x = jax.random.normal(jax.random.key(2), (2, 48, 72, 1)) * 0.05  # not square: a turn swaps the sides
    base = dihedral_mean(ARCH, params, x)
    back = to_input_frame(dihedral_mean(ARCH, params, _forward(x, flip, turns)), flip, turns)
    for got, want in zip(back, base):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-6)


def test_forward_and_inverse_are_inverses():
    a = np.arange(2 * 3 * 4).reshape(2, 3, 4)
    for flip in (False, True):
        for turns in range(4):
            np.testing.assert_array_equal(np.asarray(_inverse(_forward(a, flip, turns), flip, turns)), a)


def _move_points(rc: np.ndarray, flip: bool, turns: int, h: int, w: int) -> np.ndarray:
    """Pixel coordinates [row, col] under `_forward`: a left-right flip, then jnp.rot90 quarter turns
    (one turn sends (r, c) of an h×w image to (w - 1 - c, r) of a w×h one)."""
    r, c = rc[..., 0], rc[..., 1]
    if flip:
        c = w - 1 - c
    for _ in range(turns):
        r, c, h, w = w - 1 - c, r, w, h
    return np.stack([r, c], -1)


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("turns", [1, 2, 3])
def test_sign_rule_is_the_geometry_of_the_label_maps(flip, turns):
    # `to_input_frame` (the rule `dihedral_mean` uses) takes the label maps of transformed grasp
    # rectangles back to the label maps of the rectangles: the rule is the geometry of the targets.
    from gg.data.labels import verdict_label_maps
    from gg.nets.verdict_train import candidate_corners

    h, w = 30, 42
    rects = candidate_corners([12.0, 20.0], [15.0, 28.0], [0.4, -1.1], [12.0, 9.0])
    valid, success = np.array([True, True]), np.array([True, False])
    base = verdict_label_maps(rects, valid, success, shape=(h, w))
    hw = (w, h) if turns % 2 else (h, w)
    moved = verdict_label_maps(_move_points(rects, flip, turns, h, w), valid, success, shape=hw)
    back = to_input_frame(type(moved)(*(np.asarray(m)[None] for m in moved)), flip, turns)
    back = type(back)(*(np.asarray(m)[0] for m in back))
    np.testing.assert_allclose(back.quality, base.quality, atol=1e-6)
    covered = np.asarray(base.quality) > 0  # the angle of uncovered pixels is the background's 0
    for got, want in ((back.cos2, base.cos2), (back.sin2, base.sin2), (back.width, base.width)):
        np.testing.assert_allclose(np.asarray(got)[covered], np.asarray(want)[covered], atol=1e-5)

def test_tta_is_checked_and_changes_only_when_asked():
    params = init(jax.random.key(0), ARCH)
    d = np.full((96, 96), 0.75, np.float32)
    d[30:70, 40:52] = 0.70  # a bar: the maps are not symmetric
    a = predict_maps(ARCH, params, d)
    b = predict_maps(ARCH, params, d, tta=False)
    np.testing.assert_array_equal(np.asarray(a.quality), np.asarray(b.quality))
    assert not np.allclose(np.asarray(predict_maps(ARCH, params, d, tta=True).quality), np.asarray(a.quality))
    with pytest.raises(GGError, match="tta must be True or False"):
        predict_grasp(ARCH, params, d, tta="yes")
