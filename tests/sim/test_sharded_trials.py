"""MJX trials sharded over 4 forced CPU devices give the single-device results (issue 7):
the same verdicts and stages; trajectories agree before contact (float32 rounding that contact
dynamics amplify after it; see the test).

The 4-device run happens in a subprocess (XLA_FLAGS must be set before jax starts); it is
launched first and the 1-device reference is computed here meanwhile, so the two compiles
overlap. 6 trials do not divide 4 devices: the batch is padded to 8 and the padding cut.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from gg.sim import trials
from test_trials import six_box_trials  # same batch shape as test_trials: one shared MJX compile

REPO = Path(__file__).resolve().parents[2]


SCRIPT = textwrap.dedent(
    """
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    os.environ["JAX_PLATFORMS"] = "cpu"
    sys.path.insert(0, {tests!r})
    import jax, numpy as np
    assert jax.device_count() == 4, jax.devices()
    from gg.sim import trials
    from test_trials import six_box_trials
    sc, g = six_box_trials()
    r = trials.run_trials(sc, g, jax.random.key(0), backend="mjx")
    np.savez({out!r}, **r._asdict())
    print("SHARDED_DONE")
    """
)


@pytest.mark.slow
def test_four_devices_match_one_device(tmp_path):
    out = tmp_path / "four.npz"
    script = SCRIPT.format(tests=str(Path(__file__).parent), out=str(out))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    sc, g = six_box_trials()
    one = trials.run_trials(sc, g, jax.random.key(0), backend="mjx", devices=jax.devices()[:1])
    stdout, stderr = proc.communicate(timeout=600)
    assert "SHARDED_DONE" in stdout, stderr[-3000:]
    four = np.load(out)
    # a real mix of outcomes, so that equality is not trivially all-failures
    assert one.success.any() and not one.success.all()
    # Verdicts and stages are identical. Trajectory summaries are not bitwise equal: a split batch
    # compiles to other kernel shapes, and contact dynamics amplify their float32 rounding
    # (~3e-8 m at the approach, ~0.1 mm at the close, centimetres after the drop into the bin, on
    # the 2-core CI machine; 0 before contact on the 2-core AMD EPYC). So positions are compared only
    # before contact, at 1e-7 m: about 3x the largest difference measured there.
    for name in trials.TrialResults._fields:
        want = np.asarray(getattr(one, name))
        if not np.issubdtype(want.dtype, np.floating):
            np.testing.assert_array_equal(four[name], want, err_msg=name)
        elif name in ("com_start", "com_approach"):
            np.testing.assert_allclose(four[name], want, rtol=0, atol=1e-7, err_msg=name)
