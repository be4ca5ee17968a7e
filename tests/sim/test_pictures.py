"""Pictures: a rendered box trial (frames change, PNG/GIF written) and a contact sheet.

Skips with the reason when no offscreen OpenGL backend exists (set MUJOCO_GL=egl or osmesa;
Debian packages libegl1 / libosmesa6).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from gg.sim import Camera, Grasp6D, Scenes, objects, pictures, render_depth, trials

TOP_DOWN = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)


def _box_trials():
    box = objects.make_box((0.025, 0.02, 0.03))
    sc = Scenes([box], np.zeros(2, int), np.tile([0.0, 0.0, 0.03], (2, 1)), np.tile([1.0, 0, 0, 0], (2, 1)),
                np.arange(2))
    g = Grasp6D(np.array([[0, 0, 0.06], [0.15, 0, 0.06]], np.float32), np.repeat(TOP_DOWN[None], 2, 0),
              np.array([0.05, 0.05], np.float32))
    return sc, g


@pytest.fixture(scope="module")
def frames():
    sc, g = _box_trials()
    try:
        return pictures.trial_frames(sc, g, 0, jax.random.key(0), n_frames=4, height=48, width=64)
    except pictures.GLUnavailable as e:
        pytest.skip(f"no offscreen OpenGL: {e}")


def test_trial_frames_change_and_match_run_trials(frames):
    assert frames.frames.shape == (4, 48, 64, 3) and frames.frames.dtype == np.uint8
    # evenly spaced over the trial's 1350 steps (2.7 s of 2 ms)
    assert list(frames.steps) == [0, 450, 900, 1350]
    # consecutive frames differ: the gripper moves, the camera follows
    for a, b in zip(frames.frames[:-1], frames.frames[1:]):
        assert np.abs(a.astype(int) - b.astype(int)).mean() > 1.0
    # the replay is the C backend's trial: same verdict and the same final COM
    sc, g = _box_trials()
    r = trials.run_trials(sc, g, jax.random.key(0), backend="c")
    assert frames.success == bool(r.success[0]) and frames.stage == int(r.stage[0]) == trials.STAGE_OK
    np.testing.assert_allclose(frames.record[-1, :3], r.com_final[0], atol=1e-5)


def test_strip_png_and_gif_written(frames, tmp_path):
    import imageio.v3 as iio

    png = pictures.save_frame_strip(frames.frames, str(tmp_path / "strip.png"), labels=frames.labels, title="box")
    img = iio.imread(png)
    assert img.ndim == 3 and img.shape[1] > img.shape[0] > 50  # a wide strip
    gif = iio.imread(pictures.save_gif(frames.frames, str(tmp_path / "trial.gif")))
    assert gif.shape[0] == 4


def test_contact_sheet(tmp_path):
    sc, _ = _box_trials()
    cam = Camera(height=32, width=32, distance_m=0.5)
    depth = render_depth(sc, cam, backend="mujoco")
    try:
        path = pictures.contact_sheet(sc, str(tmp_path / "sheet.png"), depth={"nadir": depth})
    except pictures.GLUnavailable as e:
        pytest.skip(f"no offscreen OpenGL: {e}")
    import imageio.v3 as iio

    img = iio.imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 200  # 2 rows x 2 columns of panels
    # depth-only sheets need no OpenGL
    assert pictures.contact_sheet(sc, str(tmp_path / "d.png"), depth={"nadir": depth}, rgb=False)
