"""Fuzz suite (issue 23): bad input to a public entry point raises GGError, never another exception,
never a silent result.

Two parts: hypothesis-generated bad inputs (bounded, derandomized, no deadline) and a hand-written
corpus of every crash and silent wrong result the audit found. Every case goes through `_refused`,
which fails the test when the call returns or raises anything but GGError. No case reaches a
network evaluation: all are refused by the checks at the Python edge, so the suite stays fast.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import warnings

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gg.nets as nets
from gg import checks
from gg.image import PAD_MODE
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.data.h5 import read_dataset, write_dataset
from gg.geometry import Intrinsics
from gg.nets import postprocess as pp
from gg.nets import train as T
from gg.nets.arch import Arch, Layer
from gg.ortho import OrthoSettings, predict_grasp_6dof, predict_grasp_6dof_batch
from gg.ortho.grasp import Jaws
from gg.sim import objects
from gg.types import GGError

ARCH = nets.SHALLOW  # strides 2·2: sizes divisible by 4
SIZE = 64
NAN, INF = math.nan, math.inf


def fuzz(n: int):
    """Hypothesis settings of one fuzz test: n examples, reproducible, no deadline, no database."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


def _refused(fn, *args, match: str | None = None, **kw) -> GGError:
    """Call fn; pass only when it raises GGError (matching `match`), fail on a return or other exception."""
    try:
        out = fn(*args, **kw)
    except GGError as e:
        if match is not None:
            assert match.lower() in str(e).lower(), f"GGError without {match!r}: {e}"
        assert str(e), "GGError without a message"
        return e
    pytest.fail(f"{getattr(fn, '__name__', fn)} returned {type(out).__name__} silently instead of raising GGError")


@functools.cache
def _params():
    return nets.init(jax.random.key(0), ARCH)


@functools.cache
def _depth() -> np.ndarray:
    d = np.full((SIZE, SIZE), 0.6, np.float32)
    d[24:40, 20:44] = 0.55
    d[2:4, 2:6] = np.nan
    return d


def _good_kw() -> dict:
    return dict(k=1, sigma_quality=2.0, sigma_angle=2.0, sigma_width=1.0, min_distance=5, threshold=0.2,
                border=None, mode="nearest")


# --------------------------------------------------------------------------- strategies

def _not_integral(x) -> bool:
    return not (isinstance(x, float) and math.isfinite(x) and x.is_integer())


_junk = st.one_of(st.none(), st.booleans(), st.text(max_size=4), st.lists(st.integers(), max_size=2),
                  st.dictionaries(st.text(max_size=2), st.integers(), max_size=1))
_non_int = st.one_of(_junk, st.floats(allow_nan=True, allow_infinity=True).filter(_not_integral))
_bad_float = st.one_of(st.none(), st.booleans(), st.text(max_size=4), st.lists(st.floats(), max_size=2),
                       st.sampled_from([NAN, INF, -INF]), st.complex_numbers(min_magnitude=1e-3))


def _int_outside(lo: int | None, hi: int | None):
    parts = [_non_int]
    if lo is not None:
        parts.append(st.integers(max_value=lo - 1))
    if hi is not None:
        parts.append(st.integers(min_value=hi + 1))
    return st.one_of(*parts)


_bad_sigma = st.one_of(_bad_float, st.floats(max_value=-1e-6), st.floats(min_value=pp.MAX_SIGMA_PX + 1e-3))
_bad_mode = st.one_of(st.text(max_size=8).filter(lambda s: s not in PAD_MODE), st.integers(), st.none())

_bad_setting = st.one_of(
    st.tuples(st.just("k"), _int_outside(1, pp.MAX_K)),
    st.tuples(st.sampled_from(["sigma_quality", "sigma_angle", "sigma_width"]), _bad_sigma),
    st.tuples(st.just("min_distance"), _int_outside(0, None)),
    st.tuples(st.just("border"), st.one_of(st.integers(max_value=-1), _non_int.filter(lambda v: v is not None))),
    st.tuples(st.just("threshold"), _bad_float),
    st.tuples(st.just("mode"), _bad_mode),
)


@st.composite
def _wrong_units_depth(draw, batches=(None, 2, 3)):
    """A plausible scene in metres, then scaled to millimetres (×1000) or far too small (÷1000 or less);
    in a batch (size from `batches`, None for one image) one image has the wrong units."""
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    batch = draw(st.sampled_from(batches))
    shape = (SIZE, SIZE) if batch is None else (batch, SIZE, SIZE)
    d = rng.uniform(0.3, 2.0) + 0.05 * rng.standard_normal(shape)
    holes = rng.random(shape) < draw(st.floats(0.0, 0.4))
    d = np.where(holes, np.nan, d).astype(np.float32)
    scale = draw(st.one_of(st.floats(100.0, 1e4), st.floats(1e-6, 1e-2)))
    if batch is None:
        return d * np.float32(scale)
    i = draw(st.integers(0, batch - 1))  # one image of the batch has the wrong units
    d[i] *= np.float32(scale)
    return d


_DEPTH_KINDS = ("int", "complex", "str", "object", "ndim", "empty", "stride", "oversize", "ragged", "junk", "nan")


@st.composite
def _malformed_depth(draw, kinds=_DEPTH_KINDS):
    """Depth no network call accepts; "stride" (a size the strides do not divide) and "nan" (no valid
    pixel) only for `predict_grasp` / `predict_maps`: the orthographic pipeline takes any size and
    reports a scene without depth as a status."""
    kind = draw(st.sampled_from(kinds))
    rng = np.random.default_rng(draw(st.integers(0, 1000)))
    if kind == "int":
        dt = draw(st.sampled_from([np.uint8, np.uint16, np.int32, np.int64, bool]))
        return rng.integers(0, 1000, (SIZE, SIZE)).astype(dt)
    if kind == "complex":
        return _depth().astype(np.complex64)
    if kind == "str":
        return np.full((SIZE, SIZE), "0.6")
    if kind == "object":
        return np.full((SIZE, SIZE), None, dtype=object)
    if kind == "ndim":
        nd = draw(st.sampled_from([0, 1, 4, 5]))
        return np.full((2,) * nd, 0.6, np.float32)
    if kind == "empty":
        return np.zeros(draw(st.sampled_from([(0, SIZE), (SIZE, 0), (0, 0), (0, SIZE, SIZE)])), np.float32)
    if kind == "stride":
        h = draw(st.integers(5, 90).filter(lambda v: v % 4))
        return np.full((h, SIZE), 0.6, np.float32)
    if kind == "oversize":  # broadcast: a huge shape without the memory
        shape = draw(st.sampled_from([(checks.MAX_SIDE_PX + 4, 8), (8, checks.MAX_SIDE_PX + 4), (4100, 4100),
                                      (checks.MAX_BATCH_PIXELS // 4096 + 4, 64, 64)]))
        return np.broadcast_to(np.float32(0.6), shape)
    if kind == "ragged":
        rows = draw(st.lists(st.integers(1, 6), min_size=2, max_size=5).filter(lambda r: len(set(r)) > 1))
        return [[0.6] * n for n in rows]
    if kind == "junk":
        return draw(_junk)
    return np.full((SIZE, SIZE), draw(st.sampled_from([NAN, INF, -1.0, 0.0])), np.float32)  # no valid pixel


@st.composite
def _bad_params(draw):
    p = _params()
    kind = draw(st.sampled_from(["nan", "structure", "other_arch", "shape", "leaf"]))
    leaves, tree = jax.tree_util.tree_flatten(p)
    if kind == "nan":
        i = draw(st.integers(0, len(leaves) - 1))
        flat = np.array(leaves[i]).reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = draw(st.sampled_from([NAN, INF, -INF]))
        leaves = list(leaves)
        leaves[i] = jnp.asarray(flat.reshape(leaves[i].shape))
        return jax.tree_util.tree_unflatten(tree, leaves)
    if kind == "structure":
        return draw(st.sampled_from([None, [], {}, {"layers": []}, {"head": p["head"]}, {"layers": p["layers"]},
                                     {"layers": tuple(p["layers"]), "head": None}, (p["layers"], p["head"]),
                                     {"layers": [None] * len(p["layers"]), "head": p["head"]}]))
    if kind == "other_arch":
        return nets.init(jax.random.key(1), draw(st.sampled_from([nets.NARROW, nets.GGCNN])))
    if kind == "shape":
        i = draw(st.integers(0, len(leaves) - 1))
        leaves = list(leaves)
        leaves[i] = jnp.zeros(tuple(leaves[i].shape) + (2,))
        return jax.tree_util.tree_unflatten(tree, leaves)
    leaves = list(leaves)
    leaves[draw(st.integers(0, len(leaves) - 1))] = draw(st.sampled_from(["w", None, [1.0, [2.0]]]))
    return jax.tree_util.tree_unflatten(tree, leaves)


_bad_layer = st.one_of(
    st.builds(Layer, kind=st.text(max_size=6).filter(lambda s: s not in ("conv", "conv_transpose", "max_pool",
                                                                            "upsample"))),
    st.builds(Layer, kind=st.just("conv"), features=st.one_of(st.integers(max_value=0), st.just("8"), st.just(2.5))),
    st.builds(Layer, kind=st.just("conv"), features=st.just(4), kernel=st.one_of(st.integers(max_value=0),
                                                                                   st.integers(min_value=256))),
    st.builds(Layer, kind=st.just("conv"), features=st.just(4), padding=st.text(max_size=5).filter(
        lambda s: s not in ("SAME", "VALID"))),
    st.builds(Layer, kind=st.just("max_pool"), stride=st.one_of(st.integers(max_value=0), st.none())),
)
_bad_arch = st.one_of(
    _junk,
    st.builds(lambda l: Arch((l,)), _bad_layer),
    st.builds(lambda hk: dataclasses.replace(ARCH, head_kernel=hk), _int_outside(1, 255)),
    st.builds(lambda hp: dataclasses.replace(ARCH, head_padding=hp), st.text(max_size=4)),
    st.just(Arch(list(ARCH.layers))),  # a list: unhashable, cannot be static under jit
)


# --------------------------------------------------------------------------- predict_grasp / predict_maps / find_grasps

@fuzz(60)
@given(_bad_setting)
def test_fuzz_predict_settings(bad):
    name, value = bad
    kw = {**_good_kw(), name: value}
    _refused(pp.predict_grasp, ARCH, _params(), _depth(), **kw)
    if name.startswith("sigma") or name == "mode":
        _refused(pp.predict_maps, ARCH, _params(), _depth(), **{name: value})


@fuzz(40)
@given(st.one_of(_malformed_depth(), _wrong_units_depth()))
def test_fuzz_predict_depth(depth):
    _refused(pp.predict_grasp, ARCH, _params(), depth, **_good_kw())
    _refused(pp.predict_maps, ARCH, _params(), depth)


@fuzz(30)
@given(_bad_params())
def test_fuzz_predict_params(params):
    _refused(pp.predict_grasp, ARCH, params, _depth(), **_good_kw())
    _refused(pp.predict_maps, ARCH, params, _depth())


@fuzz(20)
@given(_bad_arch)
def test_fuzz_predict_arch(arch):
    _refused(pp.predict_grasp, arch, _params(), _depth(), **_good_kw())


@functools.cache
def _maps() -> pp.SmoothedMaps:
    q = np.zeros((SIZE, SIZE), np.float32)
    return pp.SmoothedMaps(q, q, q)


@st.composite
def _bad_maps(draw):
    m = _maps()
    kind = draw(st.sampled_from(["tuple", "list", "junk", "shape", "dtype", "ndim", "ragged", "oversize"]))
    if kind == "tuple":
        return tuple(m)
    if kind == "list":
        return list(m)
    if kind == "junk":
        return draw(st.one_of(_junk, st.just(m.quality)))
    i = draw(st.integers(0, 2))
    fields = list(m)
    if kind == "shape":
        fields[i] = np.zeros((SIZE, draw(st.integers(1, 80).filter(lambda w: w != SIZE))), np.float32)
    elif kind == "dtype":
        fields[i] = draw(st.sampled_from([np.full((SIZE, SIZE), "a"), np.zeros((SIZE, SIZE), bool),
                                          np.zeros((SIZE, SIZE), np.complex64),
                                          np.full((SIZE, SIZE), None, dtype=object)]))
    elif kind == "ndim":
        fields = [np.zeros((2,) * draw(st.sampled_from([0, 1, 4])), np.float32)] * 3
    elif kind == "ragged":
        fields[i] = [[0.0] * 3, [0.0] * 2]
    else:
        fields = [np.broadcast_to(np.float32(0), (checks.MAX_SIDE_PX + 1, 4))] * 3
    return pp.SmoothedMaps(*fields)


@fuzz(25)
@given(_bad_maps())
def test_fuzz_find_grasps_maps(maps):
    _refused(pp.find_grasps, maps)


_bad_peak_setting = st.one_of(
    st.tuples(st.just("k"), _int_outside(1, pp.MAX_K)),
    st.tuples(st.just("min_distance"), _int_outside(0, None)),
    st.tuples(st.just("border"), st.one_of(st.integers(max_value=-1), _non_int.filter(lambda v: v is not None))),
    st.tuples(st.just("threshold"), _bad_float),
)


@fuzz(20)
@given(_bad_peak_setting)
def test_fuzz_find_grasps_settings(bad):
    name, value = bad
    kw = dict(k=1, min_distance=5, threshold=0.2, border=None)
    _refused(pp.find_grasps, _maps(), **{**kw, name: value})


# --------------------------------------------------------------------------- orthographic pipeline

def _ortho_args(batch: int | None = None) -> dict:
    depth = _depth() if batch is None else np.stack([_depth()] * batch)
    ext = np.eye(4) if batch is None else np.stack([np.eye(4)] * batch)
    return dict(arch=ARCH, params=_params(), depth_m=depth, intrinsics=Intrinsics(80.0, 80.0, 32.0, 32.0),
                extrinsics=ext, key=jax.random.key(0))


def _call_ortho(args: dict, batched: bool, **kw):
    """The ortho entry point on `args`; a scene's failure status (not an input check) counts as a silent result."""
    a = dict(args)
    fn = predict_grasp_6dof_batch if batched else predict_grasp_6dof
    try:
        return fn(a.pop("arch"), a.pop("params"), a.pop("depth_m"), a.pop("intrinsics"), a.pop("extrinsics"),
                  a.pop("key"), **kw)
    except GGError as e:
        if "orthographic pipeline failed" in str(e):  # the bad input reached the pipeline unrefused
            return e
        raise


_bad_key = st.one_of(
    st.integers(), st.none(), st.floats(), st.text(max_size=3),
    st.sampled_from([np.zeros(3, np.uint32), np.zeros(2, np.float32), np.zeros((2, 2), np.uint32),
                     jax.random.split(jax.random.key(0), 2), np.uint32(7)]),
)
_bad_intrinsics = st.one_of(
    _junk,
    st.builds(Intrinsics, st.one_of(st.floats(max_value=0.0), st.sampled_from([NAN, INF]), st.floats(1e-30, 2.0),
                                    st.floats(3.7e3, 1e30)), st.just(80.0), st.just(32.0), st.just(32.0)),
    st.builds(Intrinsics, st.just(80.0), st.just(80.0), st.sampled_from([NAN, INF, -INF]), st.just(32.0)),
    st.builds(Intrinsics, st.just(80.0), st.just(80.0), st.just(32.0), st.sampled_from(["x", "", None, [1.0]])),
)


@st.composite
def _bad_extrinsics(draw):
    kind = draw(st.sampled_from(["shape", "nan", "scale", "mirror", "junk", "ragged"]))
    e = np.eye(4)
    if kind == "shape":
        return np.eye(draw(st.sampled_from([3, 5])))
    if kind == "nan":
        e[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = draw(st.sampled_from([NAN, INF]))
        return e
    if kind == "scale":
        e[:3, :3] *= draw(st.floats(1.01, 10.0))
        return e
    if kind == "mirror":
        e[0, 0] = -1.0
        return e
    if kind == "ragged":
        return [[1.0, 0.0], [0.0]]
    return draw(st.one_of(st.text(max_size=3), st.none(), st.just([["a"] * 4] * 4)))


_settings_fields = {
    "size": _int_outside(8, checks.MAX_SIDE_PX), "n_hypotheses": _int_outside(1, 1 << 16),
    "plane_threshold": st.one_of(_bad_float, st.floats(max_value=0.0)),
    "min_plane_fraction": st.one_of(_bad_float, st.floats(min_value=1.001), st.floats(max_value=-1e-3)),
    "sigma": _bad_sigma, "sigma_quality": _bad_sigma, "threshold": _bad_float,
    "min_distance": st.one_of(st.integers(max_value=-1), st.integers(min_value=301)),
    "radius": st.integers(max_value=-1),
    "roi": st.one_of(st.just([-0.5, 0.5, -0.5, 0.5, 0.0, 1.0]), st.just((0.5, -0.5, -0.5, 0.5, 0.0, 1.0)),
                     st.just((NAN,) * 6), st.just((0.0, 1.0)), _junk),
    "soft_temperature": st.one_of(st.floats(max_value=0.0), st.sampled_from([NAN, INF]), st.text(max_size=2)),
    "table_background": st.one_of(st.integers(), st.text(max_size=2), st.none()),
    "jaws": st.one_of(_junk, st.builds(Jaws, finger_length=st.sampled_from([NAN, INF, "x"]))),
}
_bad_ortho = st.one_of(
    st.tuples(st.just("key"), _bad_key),
    st.tuples(st.just("intrinsics"), _bad_intrinsics),
    st.tuples(st.just("extrinsics"), _bad_extrinsics()),
    st.tuples(st.just("depth_m"), st.one_of(_malformed_depth(_DEPTH_KINDS[:6] + _DEPTH_KINDS[7:10]),
                                            _wrong_units_depth(batches=(None,)))),
    st.tuples(st.just("params"), _bad_params()),
    st.tuples(st.just("kw:k"), _int_outside(1, pp.MAX_K)),
    st.tuples(st.just("kw:padding"), _int_outside(3, 149)),
    st.tuples(st.just("kw:view"), st.one_of(st.text(max_size=6), st.integers(), st.none())),
    st.tuples(st.sampled_from(sorted(_settings_fields)), st.none()),
)


@fuzz(45)
@given(_bad_ortho, st.data())
def test_fuzz_ortho(bad, data):
    name, value = bad
    args, kw = _ortho_args(), {}
    if name in _settings_fields:
        value = data.draw(_settings_fields[name])
        kw["settings"] = dataclasses.replace(OrthoSettings(), **{name: value})
    elif name.startswith("kw:"):
        kw[name[3:]] = value
    else:
        args[name] = value
    if name == "kw:view" and value in ("entropy", "mass", "front", "side", "top"):
        return  # a valid view: nothing to refuse
    _refused(_call_ortho, args, False, **kw)


@fuzz(15)
@given(st.one_of(st.tuples(st.just("key"), _bad_key),
                 st.tuples(st.just("depth_m"), _wrong_units_depth(batches=(2, 3))),
                 st.tuples(st.just("extrinsics"), st.just(np.stack([np.eye(4)] * 3))),
                 st.tuples(st.just("depth_m"), st.just(_depth()))))
def test_fuzz_ortho_batch(bad):
    name, value = bad
    args = _ortho_args(batch=2 if name != "depth_m" else None)
    if name == "depth_m":
        args["extrinsics"] = np.stack([np.eye(4)] * (value.shape[0] if value.ndim == 3 else 1))
    args[name] = value
    _refused(_call_ortho, args, True)


# --------------------------------------------------------------------------- checkpoints

@functools.cache
def _state_bytes(tmp: str) -> bytes:
    path = save_checkpoint(os.path.join(tmp, "good.msgpack"), arch=ARCH, params=_params(), meta={"epoch": 1})
    with open(path, "rb") as f:
        return f.read()


def _good_state(tmp) -> dict:
    return serialization.msgpack_restore(_state_bytes(str(tmp)))


_small_int = st.integers(-2 ** 31, 2 ** 31)  # msgpack stores 64-bit integers only
_bad_value = st.one_of(st.integers(-2 ** 31, 0), st.integers(100_000, 2 ** 31), st.text(max_size=3), st.none(),
                       st.floats(0.1, 10.0).filter(_not_integral), st.lists(_small_int, max_size=2))


@st.composite
def _bad_checkpoint(draw):
    """(mutation name, function state -> state) making a checkpoint unloadable."""
    kind = draw(st.sampled_from(["drop", "format", "version", "arch_keys", "arch_layer_keys", "arch_layer_value",
                                 "arch_head", "arch_json", "params", "json_entries"]))
    if kind == "drop":
        key = draw(st.sampled_from(["format", "arch", "params"]))
        return kind, lambda s: {k: v for k, v in s.items() if k != key}
    if kind == "format":
        v = draw(st.one_of(st.text(max_size=5), _small_int, st.none()))
        return kind, lambda s: {**s, "format": v}
    if kind == "version":
        v = draw(st.one_of(st.integers(2, 2 ** 31), st.text(max_size=2), st.floats(allow_nan=True), st.none()))
        return kind, lambda s: {**s, "version": v}

    def edit_arch(fn):
        def apply(s):
            d = json.loads(s["arch"])
            fn(d)
            return {**s, "arch": json.dumps(d)}
        return apply

    if kind == "arch_keys":
        drop = draw(st.sets(st.sampled_from(["layers", "head_kernel", "head_padding"]), min_size=1))
        extra = draw(st.booleans())

        def f(d):
            for k in drop:
                d.pop(k)
            if extra:
                d["bogus"] = 1
        return kind, edit_arch(f)
    i = draw(st.integers(0, len(ARCH.layers) - 1))
    if kind == "arch_layer_keys":
        key = draw(st.sampled_from(["kind", "features", "kernel", "stride", "padding", "dilation", None]))

        def f(d):
            if key is None:
                d["layers"][i]["bogus"] = 0
            else:
                d["layers"][i].pop(key)
        return kind, edit_arch(f)
    if kind == "arch_layer_value":
        key = draw(st.sampled_from(["kind", "features", "kernel", "stride", "padding", "dilation"]))
        v = draw(_bad_value) if key not in ("kind", "padding") else draw(st.text(max_size=3))

        def f(d):
            d["layers"][i][key] = v
        return kind, edit_arch(f)
    if kind == "arch_head":
        key = draw(st.sampled_from(["head_kernel", "head_padding", "name", "layers"]))
        v = draw(_bad_value) if key != "head_padding" else draw(st.text(max_size=3))
        if key == "name":
            v = draw(st.one_of(_small_int, st.none(), st.lists(_small_int, max_size=1)))
        if key == "layers":
            v = draw(st.one_of(_small_int, st.text(max_size=2), st.just([1, 2]), st.just([None])))

        def f(d):
            d[key] = v
        return kind, edit_arch(f)
    if kind == "arch_json":
        v = draw(st.one_of(st.just("{not json"), st.just("[]"), st.just("3"), _small_int, st.just('"ggcnn"')))
        return kind, lambda s: {**s, "arch": v}
    if kind == "params":
        v = draw(st.one_of(st.none(), _small_int, st.just({"layers": {}}),
                           st.just({"layers": {"0": {}}, "head": {}})))
        return kind, lambda s: {**s, "params": v}
    key = draw(st.sampled_from(["meta", "config"]))
    v = draw(st.sampled_from(["{bad", "[1, 2]", "3", 7]))
    return kind, lambda s: {**s, key: v}


@fuzz(45)
@given(_bad_checkpoint())
def test_fuzz_checkpoint(tmp_path_factory, bad):
    name, mutate = bad
    tmp = tmp_path_factory.getbasetemp()
    path = tmp / "bad.msgpack"
    path.write_bytes(serialization.msgpack_serialize(mutate(_good_state(tmp))))
    _refused(load_checkpoint, path)


@fuzz(10)
@given(st.binary(max_size=200))
def test_fuzz_checkpoint_bytes(tmp_path_factory, raw):
    path = tmp_path_factory.getbasetemp() / "raw.msgpack"
    path.write_bytes(raw)
    _refused(load_checkpoint, path)


# --------------------------------------------------------------------------- datasets

def _write_good_dataset(path):
    depth = np.full((2, 16, 16), 0.6, np.float32)
    rects = np.zeros((2, 1, 4, 2), np.float32)
    return write_dataset(path, depth, rects, np.ones((2, 1), bool), meta={"source": "fuzz"})


@st.composite
def _bad_dataset(draw):
    kind = draw(st.sampled_from(["drop_attr", "meta", "version", "drop_member", "member_shape", "member_type"]))
    if kind == "drop_attr":
        a = draw(st.sampled_from(["format", "meta"]))
        return lambda f: f.attrs.__delitem__(a)
    if kind == "meta":
        v = draw(st.sampled_from(["{", "[1]", "3", "null", '"x"']))
        return lambda f: f.attrs.__setitem__("meta", v)
    if kind == "version":
        v = draw(st.sampled_from(["x", "99", 99, "1.5"]))
        return lambda f: f.attrs.__setitem__("format_version", v)
    member = draw(st.sampled_from(["depth", "rects", "rect_valid", "ids", "object_names", "seeds"]))
    if kind == "drop_member":
        return lambda f: f.__delitem__(member)
    if kind == "member_shape":
        shape = draw(st.sampled_from([(3,), (1, 2), (5, 5, 5)]))

        def f(h):
            del h[member]
            h.create_dataset(member, data=np.zeros(shape, np.float32))
        return f

    def g(h):  # a group where a dataset belongs, or numbers where strings belong
        del h[member]
        if member in ("ids", "object_names"):
            h.create_dataset(member, data=np.zeros(2, np.int64))
        else:
            h.create_group(member)
    return g


@fuzz(25)
@given(_bad_dataset())
def test_fuzz_read_dataset(tmp_path_factory, mutate):
    path = tmp_path_factory.getbasetemp() / "bad.h5"
    _write_good_dataset(path)
    with h5py.File(path, "a") as f:
        mutate(f)
    _refused(read_dataset, path)


# --------------------------------------------------------------------------- training settings

@functools.cache
def _data() -> T.Data:
    depth = np.full((4, SIZE, SIZE), 0.6, np.float32)
    rects = np.zeros((4, 1, 4, 2), np.float32)
    return T.Data(depth, rects, np.ones((4, 1), bool))


_bad_train = st.one_of(
    st.tuples(st.just("batch_size"), _int_outside(1, None)),
    st.tuples(st.just("epochs"), _int_outside(0, None)),
    st.tuples(st.just("lr"), st.one_of(_bad_float, st.floats(max_value=0.0))),
    st.tuples(st.just("n_grasps"), _int_outside(1, None)),
)


@fuzz(25)
@given(_bad_train)
def test_fuzz_training_settings(bad):
    name, value = bad
    kw = dict(epochs=1, key=jax.random.key(0), batch_size=2, lr=1e-3, n_grasps=1)
    _refused(T.fit, ARCH, _params(), _data(), **{**kw, name: value})
    if name == "batch_size":
        _refused(T.train_epoch, ARCH, _params(), None, _data(), jax.random.key(0), batch_size=value)
    if name == "n_grasps":
        _refused(T.evaluate, ARCH, _params(), _data(), n_grasps=value)


# --------------------------------------------------------------------------- object files

_BOX_OBJ = "".join(f"v {x} {y} {z}\n" for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02))
_URDF = ('<?xml version="1.0"?><robot name="o"><link name="l"><inertial><mass value="{mass}"/></inertial>'
         '<collision><geometry><mesh filename="{mesh}" scale="{scale}"/></geometry></collision></link></robot>')


@st.composite
def _bad_object_file(draw):
    """(file name, bytes, {extra file name: bytes}) of an object file that cannot be loaded."""
    kind = draw(st.sampled_from(["mass", "scale", "xml", "no_mesh", "obj_floats", "obj_few", "obj_flat",
                                 "obj_nan", "mesh_bytes"]))
    good = dict(mass="0.1", mesh="m.obj", scale="1 1 1")
    if kind == "mass":
        good["mass"] = draw(st.sampled_from(["abc", "-1", "0", "nan", "inf", "1 2", ""]))
    elif kind == "scale":
        good["scale"] = draw(st.sampled_from(["a b c", "1 1", "nan nan nan", "0 0 0", "", "1,1,1"]))
    elif kind == "xml":
        full = _URDF.format(**good)
        return "o.urdf", full[:draw(st.integers(0, len(full) - 12))].encode(), {"m.obj": _BOX_OBJ.encode()}
    elif kind == "no_mesh":
        return "o.urdf", b"<robot><link name='l'><collision><geometry><box size='1 1 1'/></geometry></collision>" \
                         b"</link></robot>", {}
    else:
        obj = {"obj_floats": "v 0 0 0\nv 1 x 0\nv 0 1 0\nv 0 0 1\n", "obj_few": "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
               "obj_flat": "".join(f"v {i} {j} 0\n" for i in range(3) for j in range(3)),
               "obj_nan": "".join(f"v nan {i} 0\n" for i in range(6))}.get(kind)
        if obj is None:  # short or random bytes under a mesh suffix
            name = "m" + draw(st.sampled_from([".stl", ".ply", ".off", ".txt", ".obj"]))
            return name, draw(st.binary(max_size=60)), {}
        return "o.urdf", _URDF.format(**good).encode(), {"m.obj": obj.encode()}
    return "o.urdf", _URDF.format(**good).encode(), {"m.obj": _BOX_OBJ.encode()}


@fuzz(30)
@given(_bad_object_file())
def test_fuzz_load_objects(tmp_path_factory, bad):
    name, raw, extra = bad
    folder = tmp_path_factory.mktemp("obj")
    for n, b in {name: raw, **extra}.items():
        (folder / n).write_bytes(b)
    path = str(folder / name)
    _refused(objects.load_objects, [path])  # one file: its problem is the error
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _refused(objects.load_objects, [path, path], match="none of the 2")  # all broken: nothing to return


# --------------------------------------------------------------------------- command line

CLI_SIZE, CLI_F = 96, 100.0  # a 96 px frame, focal length 100 px (51° field of view), centred principal point
CLI_C = (CLI_SIZE - 1) / 2


@pytest.fixture(scope="session")
def cli_files(tmp_path_factory) -> dict:
    """Small depth frames (metres, millimetres as float, millimetres as uint16), good intrinsics and
    extrinsics files, and an output path, shared by the command-line cases."""
    import imageio.v3 as iio

    d = tmp_path_factory.mktemp("cli")
    depth = np.full((CLI_SIZE, CLI_SIZE), 0.6, np.float32)
    depth[30:66, 40:56] = 0.55
    np.save(d / "m.npy", depth)
    np.save(d / "mm_float.npy", depth * 1000)
    iio.imwrite(d / "mm.png", (depth * 1000).astype(np.uint16))
    (d / "cam.json").write_text(json.dumps({"fx": CLI_F, "fy": CLI_F, "ppx": CLI_C, "ppy": CLI_C}))
    (d / "ext.json").write_text(json.dumps(np.eye(4).tolist()))
    return {"dir": d, "m": d / "m.npy", "mm_float": d / "mm_float.npy", "mm": d / "mm.png", "cam": d / "cam.json",
            "ext": d / "ext.json", "out": d / "o.png"}


def _cli_refused(argv, match: str | None = None) -> str:
    """Run `gg ARGV` in-process; pass only for exit code 2 with one `gg: error:` line on stderr that is
    not an internal error, and nothing on stdout (no JSON of a silent result)."""
    import contextlib
    import io

    from gg import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    lines = err.getvalue().strip().splitlines()
    assert rc == 2, f"gg {' '.join(map(str, argv))} exited {rc}: {err.getvalue()[-500:]} {out.getvalue()[:200]}"
    assert out.getvalue() == "", f"bad input gave output: {out.getvalue()[:300]}"
    assert len(lines) == 1 and lines[0].startswith("gg: error:"), err.getvalue()
    assert "internal error" not in lines[0] and "Traceback" not in err.getvalue(), lines[0]
    if match is not None:
        assert match.lower() in lines[0].lower(), lines[0]
    return lines[0]


_tiny_or_huge = st.one_of(st.floats(1e-30, 1e-2), st.floats(1e6, 1e30))
_bad_focal = st.one_of(st.sampled_from([NAN, INF, -INF, 0.0]), st.floats(max_value=-1e-9, min_value=-1e9),
                       _tiny_or_huge)
_bad_centre = st.one_of(st.sampled_from([NAN, INF, -INF]), st.floats(-1e9, -0.51), st.floats(CLI_SIZE - 0.49, 1e9))
_bad_cli_flag = st.one_of(
    st.tuples(st.sampled_from(["--fx", "--fy"]), _bad_focal),
    st.tuples(st.sampled_from(["--cx", "--cy"]), _bad_centre),
    st.tuples(st.just("aspect"), st.one_of(st.floats(2.01, 1e3), st.floats(1e-3, 0.499))),
    st.tuples(st.just("--threshold"), st.sampled_from([NAN, INF, -INF])),
    st.tuples(st.just("--scale"), st.one_of(st.sampled_from([NAN, INF, -INF, 0.0]), st.floats(-1e9, -1e-9),
                                            st.floats(40.0, 1e6), st.floats(1e-9, 5e-5))),
    st.tuples(st.just("--k"), st.one_of(st.integers(max_value=0), st.integers(min_value=pp.MAX_K + 1))),
    st.tuples(st.just("--crop"), st.one_of(st.integers(-10 ** 6, 0), st.integers(CLI_SIZE + 1, 10 ** 6))),
    st.tuples(st.just("--scale-reference"), st.one_of(st.sampled_from([NAN, INF, -INF]), st.floats(-1e6, -1e-9),
                                                      st.floats(1e-9, 0.0499), st.floats(10.01, 1e9))),
    st.tuples(st.just("--camera-distance"), st.one_of(st.sampled_from([NAN, INF, -INF, 0.0]),
                                                      st.floats(-1e6, -1e-9))),
    st.tuples(st.just("--out"), st.one_of(st.just(""), st.text("abcdefghijklmnopqrstuvwxyz", max_size=4).filter(
        lambda t: f".{t}" not in (".png", ".jpg", ".jpeg", ".pdf", ".svg")).map(lambda t: f".{t}" if t else ""))),
    st.tuples(st.just("units"), st.sampled_from(["m_on_mm_png", "mm_on_metres", "m_on_mm_float"])),
)


@fuzz(70)
@given(_bad_cli_flag)
def test_fuzz_cli_predict_flags(cli_files, bad):
    """`gg predict` with one bad flag among good ones: exit 2, one line, no JSON."""
    flag, value = bad
    f = cli_files
    cam = {"--fx": CLI_F, "--fy": CLI_F, "--cx": CLI_C, "--cy": CLI_C}
    depth, extra, out = f["m"], [], f["out"]
    if flag in cam:
        cam[flag] = value
    elif flag == "aspect":
        cam["--fy"] = CLI_F * value
    elif flag == "--out":
        out = f["dir"] / f"o{value}"
    elif flag == "units":
        depth, extra = {"m_on_mm_png": (f["mm"], ["--units", "m"]), "mm_on_metres": (f["m"], ["--units", "mm"]),
                        "m_on_mm_float": (f["mm_float"], [])}[value]
    else:
        extra = [f"{flag}={value}"]  # "=": argparse would read a value such as -inf or -1e-9 as a flag
    argv = ["predict", depth, *[f"{k}={v}" for k, v in cam.items()], *extra, f"--out={out}"]
    _cli_refused(argv)
    if flag not in cam and flag != "aspect":  # the same refusal without intrinsics
        _cli_refused(["predict", depth, *extra, f"--out={out}"])


@st.composite
def _bad_cli_file(draw):
    """(what, suffix, bytes) of a depth, intrinsics or extrinsics file `gg predict` must refuse."""
    what = draw(st.sampled_from(["depth", "intrinsics", "extrinsics"]))
    if what == "depth":
        suffix = draw(st.sampled_from([".npy", ".png", ".tif", ".tiff", ".exr", ".jpg", ".txt", ""]))
        return what, suffix, draw(st.binary(max_size=64))
    if what == "intrinsics":
        kind = draw(st.sampled_from(["junk", "json"]))
        if kind == "junk":
            return what, draw(st.sampled_from([".json", ".yaml"])), draw(st.binary(max_size=40))
        fields = {"fx": CLI_F, "fy": CLI_F, "ppx": CLI_C, "ppy": CLI_C}
        key = draw(st.sampled_from(sorted(fields) + ["width", "height"]))
        numbers = [-1, 10 ** 7] if key in ("ppx", "ppy") else [-1, 0, 10 ** 7, 1e-30]  # 0 is a principal point
        fields[key] = draw(st.one_of(st.none(), st.text(max_size=3), st.sampled_from(numbers),
                                     st.lists(st.integers(), max_size=2)))
        if key in ("width", "height") and fields[key] in (CLI_SIZE, None):
            fields[key] = -1
        return what, ".json", json.dumps(fields).encode()
    e = np.eye(4)
    kind = draw(st.sampled_from(["scale", "mirror", "nan", "far", "row", "shape", "junk"]))
    if kind == "scale":
        e[:3, :3] *= draw(st.floats(1.01, 100.0))
    elif kind == "mirror":  # one axis flipped: det -1
        i = draw(st.integers(0, 2))
        e[i, i] = -1.0
    elif kind == "nan":
        e[draw(st.integers(0, 3)), draw(st.integers(0, 3))] = np.nan
    elif kind == "far":
        e[:3, 3] = draw(st.floats(101.0, 1e9))
    elif kind == "row":
        e[3, draw(st.integers(0, 2))] = draw(st.floats(0.01, 10.0))
    elif kind == "shape":
        e = np.eye(draw(st.sampled_from([2, 3, 5])))
    else:
        return what, ".json", draw(st.binary(max_size=30))
    return what, ".json", json.dumps(e.tolist()).encode()  # NaN as JSON's common extension


@fuzz(50)
@given(_bad_cli_file())
def test_fuzz_cli_predict_files(cli_files, bad):
    what, suffix, raw = bad
    f = cli_files
    path = f["dir"] / f"fuzz_{what}{suffix}"
    path.write_bytes(raw)
    if what == "depth":
        _cli_refused(["predict", path, "--out", f["out"]])
    elif what == "intrinsics":
        _cli_refused(["predict", f["m"], "--intrinsics", path, "--out", f["out"]])
    else:
        _cli_refused(["predict", f["m"], "--intrinsics", f["cam"], "--extrinsics", path, "--out", f["out"]])


# --------------------------------------------------------------------------- hand-written corpus

def test_corpus_checkpoint(tmp_path):
    """A checkpoint without `arch`, with a partial arch dict, or a partial layer: GGError naming it."""
    state = _good_state(tmp_path)
    arch = json.loads(state["arch"])
    cases = {
        "no_arch": {k: v for k, v in state.items() if k != "arch"},
        "arch_only_layers": {**state, "arch": json.dumps({"layers": arch["layers"]})},
        "arch_no_layers": {**state, "arch": json.dumps({k: v for k, v in arch.items() if k != "layers"})},
        "layer_no_kind": {**state, "arch": json.dumps({**arch, "layers": [{"features": 4}] + arch["layers"][1:]})},
        "no_params": {k: v for k, v in state.items() if k != "params"},
        "bad_meta": {**state, "meta": "{"},
    }
    for name, s in cases.items():
        path = tmp_path / f"{name}.msgpack"
        path.write_bytes(serialization.msgpack_serialize(s))
        _refused(load_checkpoint, path, match=str(path))
    _refused(load_checkpoint, tmp_path / "no_arch.msgpack", match="no 'arch'")
    _refused(load_checkpoint, tmp_path / "arch_only_layers.msgpack", match="head_kernel")
    _refused(save_checkpoint, tmp_path / "x.msgpack", arch=ARCH, params=_params(), meta={"f": object()})
    _refused(Arch.from_dict, {"layers": []})
    _refused(nets.get_arch, ["ggcnn"])


def test_corpus_dataset_without_meta(tmp_path):
    path = _write_good_dataset(tmp_path / "d.h5")
    with h5py.File(path, "a") as f:
        del f.attrs["meta"]
    _refused(read_dataset, path, match="no 'meta' attribute")


def test_corpus_batch_size_zero(tmp_path):
    """`gg search --batch-size 0` used to divide by zero in train_epoch."""
    _refused(T.train_epoch, ARCH, _params(), None, _data(), jax.random.key(0), batch_size=0, match="batch_size")
    _refused(T.fit, ARCH, _params(), _data(), epochs=1, key=jax.random.key(0), batch_size=0, match="batch_size")
    _refused(T.fit, ARCH, _params(), _data(), epochs=1, key=jax.random.key(0), batch_size=5, match="fewer")
    cfg = T.TrainConfig(data=str(tmp_path / "none.h5"), out_dir=str(tmp_path / "run"), arch="shallow", batch_size=0)
    _refused(T.train, cfg, match="batch_size")
    _refused(T.train, dataclasses.replace(cfg, batch_size=4, val_fraction=NAN), match="val_fraction")
    _refused(T.train, dataclasses.replace(cfg, batch_size=4, lr=0.0), match="lr")
    from gg.search.beam import make_trainer
    _refused(make_trainer, _data(), _data(), batch_size=0, match="batch_size")


def test_corpus_load_objects(tmp_path):
    """trimesh / XML / float errors become GGError; one broken file no longer aborts a multi-file load."""
    (tmp_path / "m.obj").write_text(_BOX_OBJ)
    (tmp_path / "good.urdf").write_text(_URDF.format(mass="0.1", mesh="m.obj", scale="1 1 1"))
    (tmp_path / "bad_mass.urdf").write_text(_URDF.format(mass="abc", mesh="m.obj", scale="1 1 1"))
    (tmp_path / "bad_xml.urdf").write_text("<robot><link>")
    (tmp_path / "junk.stl").write_bytes(b"\x00" * 10)
    (tmp_path / "junk.txt").write_text("hello")
    (tmp_path / "bad_ply.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    for name, match in (("bad_mass.urdf", "could not convert"), ("bad_xml.urdf", "ParseError"),
                        ("junk.stl", "fewer than 4"), ("junk.txt", "not supported"), ("bad_ply.ply", "cannot load")):
        _refused(objects.load_objects, [str(tmp_path / name)], match=match)
    paths = [str(tmp_path / n) for n in ("bad_mass.urdf", "good.urdf", "bad_xml.urdf", "junk.stl")]
    with pytest.warns(UserWarning, match="skipping") as rec:
        out = objects.load_objects(paths)
    assert [o.source for o in out] == [paths[1]]  # the good one, the three broken ones skipped with warnings
    assert sum("skipping" in str(w.message) for w in rec) == 3
    _refused(objects.load_objects, [str(tmp_path / "missing.obj"), paths[1]], match="missing")
    _refused(objects.load_objects, [paths[1]], scale=NAN, match="scale")
    _refused(objects.load_objects, [paths[1]], mass=-1.0, match="mass")
    _refused(objects.load_objects, [paths[1]], indices=["0"], match="integer")
    _refused(objects.load_objects, [paths[1]], indices=[5], match="out of range")
    _refused(objects.load_objects, 3, match="split_or_paths")
    _refused(objects.make_object, "o", [np.eye(4, 3)], NAN, match="mass")


def test_corpus_api(tmp_path):
    """Ragged lists, NaN sigma, a tuple to find_grasps, NaN params / threshold, both depth-unit errors, size caps."""
    arch, params, d = ARCH, _params(), _depth()
    _refused(pp.predict_grasp, arch, params, [[0.6, 0.6], [0.6]], match="rectangular")
    _refused(pp.predict_grasp, arch, params, d, sigma_quality=NAN, match="sigma_quality")
    _refused(pp.predict_maps, arch, params, d, sigma_width=INF, match="sigma_width")
    _refused(pp.predict_grasp, arch, params, d, sigma_angle=1e6, match="sigma_angle")
    _refused(pp.predict_grasp, arch, params, d, threshold=NAN, match="threshold")
    _refused(pp.predict_grasp, arch, params, d, k=10 ** 9, match="k")
    _refused(pp.predict_grasp, arch, params, d, min_distance=-1, match="min_distance")
    _refused(pp.predict_grasp, arch, params, d, border=2.5, match="border")
    nan_params = jax.tree.map(lambda a: a * jnp.nan, params)
    for fn in (pp.predict_grasp, pp.predict_maps):
        _refused(fn, arch, nan_params, d, match="NaN")
        _refused(fn, arch, params, d * 1000, match="millimetres")
        _refused(fn, arch, params, d / 1000, match="below 0.05")
        _refused(fn, arch, params, np.broadcast_to(np.float32(0.6), (10000, 10000)), match="crop or resize")
    batch = np.stack([d, d * 1000, d])
    _refused(pp.predict_grasp, arch, params, batch, match="image 1 of the batch")
    maps = pp.SmoothedMaps(*(np.zeros((SIZE, SIZE), np.float32),) * 3)
    _refused(pp.find_grasps, tuple(maps), match="SmoothedMaps")
    _refused(pp.find_grasps, maps, threshold=NAN, match="threshold")


def test_corpus_ortho():
    """An int or None key, a batch of keys, NaN params, millimetres and bad settings to the ortho pipeline."""
    for key in (0, None, 1.5, jax.random.split(jax.random.key(0), 2)):
        _refused(_call_ortho, {**_ortho_args(), "key": key}, False, match="PRNG key")
        _refused(_call_ortho, {**_ortho_args(2), "key": key}, True, match="PRNG key")
    _refused(_call_ortho, {**_ortho_args(), "params": jax.tree.map(lambda a: a * jnp.nan, _params())}, False,
             match="NaN")
    _refused(_call_ortho, {**_ortho_args(), "depth_m": _depth() * 1000}, False, match="millimetres")
    _refused(_call_ortho, {**_ortho_args(), "depth_m": [[0.6], [0.6, 0.6]]}, False, match="rectangular")
    _refused(_call_ortho, {**_ortho_args(), "extrinsics": [[1.0], [0.0, 1.0]]}, False, match="extrinsics")
    for cam, match in ((Intrinsics(1e-30, 80.0, 32.0, 32.0), "field of view"),
                       (Intrinsics(8e4, 8e4, 32.0, 32.0), "field of view"),
                       (Intrinsics(80.0, 400.0, 32.0, 32.0), "differ by more than")):
        _refused(_call_ortho, {**_ortho_args(), "intrinsics": cam}, False, match=match)
        _refused(_call_ortho, {**_ortho_args(2), "intrinsics": cam}, True, match=match)
    _refused(_call_ortho, _ortho_args(), False, k="3", match="k")
    _refused(_call_ortho, _ortho_args(), False, settings=OrthoSettings(sigma_quality=NAN), match="sigma_quality")
    _refused(_call_ortho, _ortho_args(), False, settings=OrthoSettings(roi=[0, 1, 0, 1, 0, 1]), match="roi")


def test_corpus_cli(cli_files, monkeypatch):
    """The audit's command-line cases: intrinsics (mirroring, zero, NaN, absurd), units, --out without a
    suffix, a small TIFF declaring a 10000x10000 frame (refused before decoding), --threshold nan,
    `gg search --batch-size 0`; each one line and exit code 2."""
    import tifffile

    from gg import cli

    f = cli_files
    cam = ["--fy", CLI_F, "--cx", CLI_C, "--cy", CLI_C]
    for fx, match in (("-400", "fx = -400.0 must be a finite number > 0"), ("0", "fx = 0.0"), ("nan", "fx = nan"),
                      ("1e-30", "field of view"), ("4e6", "field of view")):
        _cli_refused(["predict", f["m"], f"--fx={fx}", *cam, "--out", f["out"]], match=match)
    _cli_refused(["predict", f["m"], "--fx", CLI_F, "--fy", 3 * CLI_F, "--cx", CLI_C, "--cy", CLI_C, "--out", f["out"]],
                 match="differ by more than")
    _cli_refused(["predict", f["m"], "--units", "mm", "--out", f["out"]], match="looks like metres read as millimetres")
    _cli_refused(["predict", f["m"], "--scale", "1e-4", "--out", f["out"]], match="closer than any depth camera")
    assert (cli.MIN_PLAUSIBLE_DEPTH_M, cli.MAX_PLAUSIBLE_DEPTH_M) == (checks.MIN_PLAUSIBLE_DEPTH_M,
                                                                       checks.MAX_PLAUSIBLE_DEPTH_M)
    _cli_refused(["predict", f["mm"], "--units", "m", "--out", f["out"]], match="looks like millimetres")
    _cli_refused(["predict", f["m"], "--out", f["dir"] / "noext"], match="unknown picture type ''")
    _cli_refused(["predict", f["m"], "--threshold", "nan", "--out", f["out"]], match="--threshold must be a finite")
    big = f["dir"] / "bomb.tiff"
    tifffile.imwrite(big, np.zeros((10000, 10000), np.float32), compression="zlib")
    assert big.stat().st_size < 600_000  # under 600 KB on disk, 400 MB decoded

    def no_decoding(*a):
        raise AssertionError("the pixels were decoded before the size check")

    with monkeypatch.context() as m:
        m.setattr(cli, "_read_raw", no_decoding)
        _cli_refused(["predict", big, "--out", f["out"]], match="10000x10000 (width x height) depth frame exceeds")
        np.lib.format.open_memmap(f["dir"] / "wide.npy", mode="w+", dtype=np.float32, shape=(8, 5000))
        _cli_refused(["predict", f["dir"] / "wide.npy", "--out", f["out"]], match="5000x8")
    data = _write_good_dataset(f["dir"] / "d.h5")
    _cli_refused(["search", "--start", "shallow", "--data", data, "--out", f["dir"] / "s", "--batch-size", 0],
                 match="batch_size")
    assert not (f["dir"] / "s").exists()


def test_cli_reports_a_bug_apart_from_bad_input(cli_files, monkeypatch):
    """Only GGError and OS errors are bad input (code 2); any other exception is a bug of gg: one line
    asking for a report, code 1, no traceback unless GG_TRACEBACK is set."""
    import contextlib
    import io

    from gg import cli

    def run(exc):
        def boom(args):
            raise exc
        monkeypatch.setitem(cli.COMMANDS, "predict", cli.COMMANDS["predict"]._replace(run=boom))
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli.main(["predict", str(cli_files["m"]), "--out", str(cli_files["out"])])
        return rc, err.getvalue()

    for exc in (KeyError("arch"), ValueError("operands could not be broadcast"), ZeroDivisionError("division by zero"),
                IndexError("index 3 is out of bounds"), TypeError("'NoneType' object is not subscriptable")):
        rc, err = run(exc)
        lines = err.strip().splitlines()
        assert rc == 1 and len(lines) == 1, err
        assert lines[0].startswith("gg: error: internal error in gg predict (" + type(exc).__name__), lines[0]
        assert "this is a bug in gg" in lines[0] and "report it" in lines[0] and "Traceback" not in err
    rc, err = run(GGError("depth image not found: x.npy"))
    assert (rc, err.strip()) == (2, "gg: error: depth image not found: x.npy")
    rc, err = run(PermissionError(13, "Permission denied", "o.png"))
    assert rc == 2 and "PermissionError" in err and "internal error" not in err
    monkeypatch.setenv("GG_TRACEBACK", "1")
    rc, err = run(KeyError("arch"))
    assert rc == 1 and "Traceback" in err and "internal error" in err


def test_cli_train_lines_are_strict_json(cli_files, monkeypatch):
    """`gg train`'s per-epoch lines and summary stay valid JSON when a metric is NaN (null, not NaN)."""
    import contextlib
    import io

    from gg import cli
    from gg.nets.checkpoint import Checkpoint

    def fake_train(config, *, callback=None, progress=False, allow_changed=()):
        callback({"epoch": 1, "train/loss": 0.5, "val/iou": NAN, "val/loss": INF})
        return Checkpoint(None, None, None, None, {"epoch": 1, "best_val_iou": NAN})

    monkeypatch.setattr(T, "train", fake_train)
    data = _write_good_dataset(cli_files["dir"] / "t.h5")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["train", "--data", str(data), "--arch", "shallow", "--epochs", "1", "--no-progress",
                         "--out", str(cli_files["dir"] / "run")]) == 0

    def no_constant(name):
        raise AssertionError(f"invalid JSON constant {name}")

    lines = [json.loads(line, parse_constant=no_constant) for line in out.getvalue().splitlines()]
    assert lines[0]["val/iou"] is None and lines[0]["val/loss"] is None and lines[-1]["best_val_iou"] is None


def test_corpus_run_trials():
    """run_trials: an object index out of range, a NaN scene position, a 5 m opening, a NaN grasp."""
    from gg.sim import Scenes, trials
    from gg.types import Grasp6D

    box = objects.make_box()
    sc = Scenes([box], np.zeros(2, np.int64), np.array([[0, 0, 0.03]] * 2), np.array([[1.0, 0, 0, 0]] * 2),
                np.zeros(2, np.int64), {})
    rot = np.diag([1.0, -1.0, -1.0]).astype(np.float32)
    g = Grasp6D(np.array([[0, 0, 0.06]] * 2, np.float32), np.stack([rot, rot]), np.array([0.05, 0.05], np.float32))
    key = jax.random.key(0)
    run = functools.partial(trials.run_trials, backend="c")
    _refused(run, dataclasses.replace(sc, object_index=np.array([0, 1])), g, key, match="object_index")
    _refused(run, dataclasses.replace(sc, position=np.array([[0, 0, 0.03], [NAN, 0, 0.03]])), g, key,
             match="scenes.position must be finite")
    _refused(run, sc, g._replace(width=np.array([0.05, 5.0], np.float32)), key, match="maximum opening")
    _refused(run, sc, g._replace(position=np.array([[0, 0, 0.06], [NAN, 0, 0.06]], np.float32)), key, match="NaN")
    _refused(run, sc, g, key, backend="gpu", match="backend")


def test_checks_accept_valid_inputs():
    """The checks refuse only bad input: valid calls (and check_depth=False) still return results."""
    arch, params, d = ARCH, _params(), _depth()
    g = pp.predict_grasp(arch, params, d, k=2, min_distance=5, threshold=-1e9)
    assert g.valid.shape == (2,)
    far = pp.predict_grasp(arch, params, d * 1000, k=2, min_distance=5, threshold=-1e9, check_depth=False)
    assert far.valid.shape == (2,)
    maps = pp.predict_maps(arch, params, np.stack([d, d]), sigma_quality=0.0)
    assert pp.find_grasps(maps, k=np.int64(2), min_distance=5.0, threshold=-1e9).valid.shape == (2, 2)
    # a distance beyond the image is clamped to its side: no peak, no huge padding
    assert not pp.find_grasps(maps, k=1, min_distance=10 ** 9, threshold=jnp.float32(-1e9)).valid.any()
    assert checks.check_key(jax.random.key(1)) is not None
    assert checks.check_key(jax.random.PRNGKey(1)) is not None


def test_save_scenes_unique_temporaries(tmp_path, monkeypatch):
    """Two writers of one scenes file never share a temporary file: each uses its own name in the folder."""
    from gg.sim import scenes as sc
    from gg.sim.types import Scenes

    names = []
    real = sc._write_scenes
    monkeypatch.setattr(sc, "_write_scenes", lambda tmp, s: (names.append(tmp), real(tmp, s)))
    box = objects.make_box()
    s = Scenes([box], np.zeros(1, np.int64), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(1, np.int64),
               {"n": 1})
    out = str(tmp_path / "scenes.h5")
    sc.save_scenes(out, s)
    sc.save_scenes(out, s)
    assert len(set(names)) == 2 and all(os.path.dirname(n) == str(tmp_path) for n in names)
    assert all(str(os.getpid()) in os.path.basename(n) for n in names)
    assert sorted(os.listdir(tmp_path)) == ["scenes.h5"]  # temporaries replaced or removed
    assert sc.load_scenes(out).settings == {"n": 1}
