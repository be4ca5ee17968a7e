"""TrainConfig.init_from: fine-tuning from a checkpoint or a named model, its checks, its resume rule,
and that a fresh-init run (init_from "") is the run it was before the field existed."""

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from gg import cli
from gg.nets import train as T
from gg.nets.arch import NARROW, init
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.nets.ensemble import stack
from gg.rundir import tree_digest
from gg.types import GGError
from test_train import TINY, _np_params, tiny_dataset  # the shallow net on 64 px images of test_train

REPO = Path(__file__).resolve().parents[2]
# The last commit whose gg/nets/train.py had no init_from: the reference for fresh-init runs.
BEFORE_INIT_FROM = "7a0eff7690aff05f5f729835abf12555081cc0d6"
# TrainConfig.to_dict()'s keys before init_from existed (a fresh run's stored config keeps exactly these).
OLD_CONFIG_KEYS = {"data", "out_dir", "arch", "epochs", "seed", "batch_size", "lr", "augment", "val_fraction",
                   "n_grasps"}


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny.h5")


@pytest.fixture(scope="module")
def start(tmp_path_factory):
    """A gg checkpoint of TINY params that no seed's `init` gives, as trained runs store them."""
    params = _np_params(TINY, 7, scale=0.2)
    path = save_checkpoint(tmp_path_factory.mktemp("start") / "start.msgpack", arch=TINY, params=params,
                           opt_state=T.make_optimizer().init(params), meta={"epoch": 3})
    return path, params


def _equal_trees(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _old_train_module(monkeypatch):
    """gg/nets/train.py as it was before init_from, run against today's rest of gg.

    Its jitted per-batch builders are replaced by today's (the same functions: init_from changes
    what `TrainConfig` and `train` do around them), so one compile serves both versions."""
    try:
        src = subprocess.run(["git", "-C", str(REPO), "show", f"{BEFORE_INIT_FROM}:gg/nets/train.py"],
                             capture_output=True, text=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"the git history with commit {BEFORE_INIT_FROM[:12]} is not available")
    assert "init_from" not in src
    name = "gg_nets_train_before_init_from"
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    monkeypatch.setitem(sys.modules, name, module)  # dataclasses looks its module up
    exec(compile(src, f"{BEFORE_INIT_FROM[:12]}:gg/nets/train.py", "exec"), module.__dict__)
    for name in ("_order_fn", "_batch_step_fn", "_eval_loss_fn", "_matches"):
        setattr(module, name, getattr(T, name))
    return module


# ----------------------------------------------------------------------------- init_from "" is unchanged

def test_fresh_config_stores_the_old_keys():
    cfg = T.TrainConfig(data="d.h5", out_dir="o", arch=TINY)
    assert cfg.init_from == "" and set(cfg.to_dict()) == OLD_CONFIG_KEYS
    assert T.TrainConfig(data="d.h5", out_dir="o", init_from="x.msgpack").to_dict()["init_from"] == "x.msgpack"


def test_fresh_run_is_bit_for_bit_the_old_run_and_resumes_old_folders(tmp_path, dataset_file, monkeypatch, start):
    old = _old_train_module(monkeypatch)
    cfg = dict(data=str(dataset_file), arch=TINY, epochs=1, seed=5)
    run = tmp_path / "run"
    old.train(old.TrainConfig(out_dir=str(run), **cfg))
    run.rename(tmp_path / "by_old")
    new = T.train(T.TrainConfig(out_dir=str(run), **cfg))
    for name in (T.LAST, T.BEST):  # same params, optimizer state, RNG key, history and config, to the byte
        assert (run / name).read_bytes() == (tmp_path / "by_old" / name).read_bytes(), name
    assert set(new.config) == OLD_CONFIG_KEYS | {"data_digest"}
    # The epoch-0 params are `init` with the first of the seed's three keys, as before.
    zero = T.train(T.TrainConfig(out_dir=str(tmp_path / "zero"), **{**cfg, "epochs": 0}))
    _equal_trees(zero.params, init(jax.random.split(jax.random.key(5), 3)[0], TINY))
    # A folder written by the old code resumes with the new one (epoch 1 is not redone) ...
    seen = []
    T.train(T.TrainConfig(out_dir=str(tmp_path / "by_old"), **{**cfg, "epochs": 2}),
            callback=lambda m: seen.append(m["epoch"]))
    assert seen == [2]
    # ... but not as a fine-tuning run: the start weights are part of what defines a run.
    with pytest.raises(GGError, match=r"different settings \(init_digest, init_from;.*start weights"):
        T.train(T.TrainConfig(out_dir=str(tmp_path / "by_old"), init_from=str(start[0]), **cfg))


# ----------------------------------------------------------------------------- starting from weights

def test_init_from_checkpoint_starts_at_its_params(tmp_path, dataset_file, start):
    path, params = start
    cfg = dict(data=str(dataset_file), arch=TINY, seed=5)
    zero = T.train(T.TrainConfig(out_dir=str(tmp_path / "zero"), epochs=0, init_from=str(path), **cfg))
    _equal_trees(zero.params, params)  # the optimizer state of the file is not used: a fresh RMSProp state
    _equal_trees(zero.opt_state, T.make_optimizer().init(params))
    assert zero.config["init_from"] == str(path) and zero.config["init_digest"] == tree_digest(params)
    one = T.train(T.TrainConfig(out_dir=str(tmp_path / "one"), epochs=1, init_from=str(path), **cfg))
    assert np.isfinite(one.meta["history"][0]["train/loss"])
    assert not np.array_equal(one.params["head"]["kernel"], params["head"]["kernel"])  # it trained
    stored = load_checkpoint(tmp_path / "one" / T.LAST)
    assert stored.config["init_digest"] == tree_digest(params) and stored.meta["epoch"] == 1
    # Starting from the params a fresh run of the same seed would draw gives exactly that run:
    # the split, the shuffles and the optimizer are untouched by init_from.
    p0 = init(jax.random.split(jax.random.key(5), 3)[0], TINY)
    p0_file = save_checkpoint(tmp_path / "p0.msgpack", arch=TINY, params=p0)
    fresh = T.train(T.TrainConfig(out_dir=str(tmp_path / "fresh"), epochs=1, **cfg))
    tuned = T.train(T.TrainConfig(out_dir=str(tmp_path / "tuned"), epochs=1, init_from=str(p0_file), **cfg))
    _equal_trees(tuned.params, fresh.params)
    assert tuned.meta["history"] == fresh.meta["history"]
    # A fresh run's folder is not resumed as a fine-tuning run.
    with pytest.raises(GGError, match="init_from"):
        T.train(T.TrainConfig(out_dir=str(tmp_path / "fresh"), epochs=1, init_from=str(p0_file), **cfg))


def test_init_from_named_models(tmp_path, dataset_file, shared_weights):
    from gg.nets.weights import load_model

    cfg = dict(data=str(dataset_file), epochs=0)
    for name in ("rss", "ggcnn"):  # both GG-CNN: the default arch
        ck = T.train(T.TrainConfig(out_dir=str(tmp_path / name), init_from=name, **cfg))
        _equal_trees(ck.params, load_model(name)[1])
        assert ck.config["init_from"] == name and ck.config["init_digest"] == tree_digest(load_model(name)[1])
    ck = T.train(T.TrainConfig(out_dir=str(tmp_path / "plus"), arch="ggcnn_plus", init_from="ggcnn_plus", **cfg))
    assert ck.arch.name == "ggcnn_plus"


def test_init_from_refusals(tmp_path, dataset_file, start, monkeypatch):
    def refused(match, arch=TINY, **kw):
        with pytest.raises(GGError, match=match):
            T.train(T.TrainConfig(data=str(dataset_file), out_dir=str(tmp_path / "run"), arch=arch, epochs=1, **kw))
        assert not (tmp_path / "run").exists()

    refused(r"init_from '.*missing\.msgpack': weights file not found, and not a model name \(rss, ggcnn",
            init_from=str(tmp_path / "missing.msgpack"))
    (tmp_path / "junk.msgpack").write_bytes(b"\x93garbage")
    refused(r"init_from '.*junk\.msgpack': cannot read .* as a gg checkpoint", init_from=str(tmp_path / "junk.msgpack"))
    (tmp_path / "w.bin").write_bytes(b"")
    refused(r"init_from '.*w\.bin': .*unknown weights format", init_from=str(tmp_path / "w.bin"))
    narrow = save_checkpoint(tmp_path / "narrow.msgpack", arch=NARROW, params=_np_params(NARROW, 0))
    refused(r"init_from '.*narrow\.msgpack' holds weights of architecture narrow \(.*\), but the run's arch is "
            r"shallow \(.*\); set arch to narrow \(gg train --arch narrow\)", init_from=str(narrow))
    refused(r"init_from 'ggcnn' holds weights of architecture ggcnn .* run's arch is shallow", init_from="ggcnn")
    # arch left at its default is the default, never guessed from the weights.
    refused(r"init_from 'ggcnn_plus' holds weights of architecture ggcnn_plus .* run's arch is ggcnn \(.*\) "
            r"\(TrainConfig's default; the architecture is never taken from init_from\)",
            arch=T.TrainConfig.arch, init_from="ggcnn_plus")
    bad = _np_params(TINY, 1)
    bad["layers"][1]["kernel"] = bad["layers"][1]["kernel"].at[0, 0, 0, 0].set(np.nan)
    nan = save_checkpoint(tmp_path / "nan.msgpack", arch=TINY, params=bad)
    refused(r"init_from '.*nan\.msgpack': params hold NaN or inf", init_from=str(nan))
    ens = save_checkpoint(tmp_path / "ens.msgpack", arch=TINY, params=stack([start[1], start[1]]))
    refused(r"init_from '.*ens\.msgpack' holds an ensemble of 2 networks", init_from=str(ens))
    refused("init_from must be a non-empty string", init_from=None)
    monkeypatch.setenv("GG_SHARED", str(tmp_path / "nowhere"))
    refused(r"init_from 'rss': the published RSS weights are not at .*nowhere", arch="ggcnn", init_from="rss")


# ----------------------------------------------------------------------------- resuming

def test_resume_keeps_the_start_weights(tmp_path, dataset_file, start):
    path, params = start
    cfg = dict(data=str(dataset_file), arch=TINY, seed=9, init_from=str(path))
    run = tmp_path / "run"
    T.train(T.TrainConfig(out_dir=str(run), epochs=1, **cfg))
    other = save_checkpoint(tmp_path / "other.msgpack", arch=TINY, params=_np_params(TINY, 8))
    for init_from, names in ((str(other), "init_digest, init_from"), ("", "init_digest, init_from")):
        with pytest.raises(GGError, match=rf"different settings \({names}; .*init_digest is the content of the start "
                                          r"weights \(init_from\)\); .*--allow-changed"):
            T.train(T.TrainConfig(out_dir=str(run), epochs=2, **{**cfg, "init_from": init_from}))
    # The same weights at another path: named, and resumable when allowed by name.
    moved = Path(shutil.copy(path, tmp_path / "moved.msgpack"))
    with pytest.raises(GGError, match=r"different settings \(init_from;"):
        T.train(T.TrainConfig(out_dir=str(run), epochs=1, **{**cfg, "init_from": str(moved)}))
    T.train(T.TrainConfig(out_dir=str(run), epochs=1, **{**cfg, "init_from": str(moved)}), allow_changed=["init_from"])
    # Other weights under the same name: their content is compared.
    save_checkpoint(moved, arch=TINY, params=_np_params(TINY, 8))
    with pytest.raises(GGError, match=r"different settings \(init_digest;"):
        T.train(T.TrainConfig(out_dir=str(run), epochs=1, **{**cfg, "init_from": str(moved)}),
                allow_changed=["init_from"])
    # The same init_from continues from last.msgpack (not from the start weights): the run an
    # uninterrupted one makes.
    seen = []
    resumed = T.train(T.TrainConfig(out_dir=str(run), epochs=2, **cfg), callback=lambda m: seen.append(m["epoch"]))
    assert seen == [2]
    full = T.train(T.TrainConfig(out_dir=str(tmp_path / "full"), epochs=2, **cfg))
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    assert resumed.meta["history"] == full.meta["history"]
    assert load_checkpoint(run / T.LAST).config == full.config | {"out_dir": str(run)}


# ----------------------------------------------------------------------------- gg train --init-from

def test_cli_init_from_reaches_the_config(tmp_path, monkeypatch, capsys):
    seen = []

    def fake_train(config, **kw):
        seen.append(config)
        return T.Checkpoint(TINY, None, None, {}, {"epoch": config.epochs, "best_val_iou": None})

    monkeypatch.setattr(T, "train", fake_train)
    (tmp_path / "d.h5").write_bytes(b"")
    argv = ["train", "--data", str(tmp_path / "d.h5"), "--epochs", "1", "--out", str(tmp_path / "run"), "--no-progress"]
    assert cli.main([*argv, "--init-from", "runs/a/best.msgpack"]) == 0
    assert cli.main(argv) == 0
    assert [c.init_from for c in seen] == ["runs/a/best.msgpack", ""]
    capsys.readouterr()
    assert cli.main(["train", "--help"]) == 0
    assert "--init-from PATH_OR_NAME" in capsys.readouterr().out


def test_cli_init_from_error_is_one_line(tmp_path, capsys):
    (tmp_path / "d.h5").write_bytes(b"")
    rc = cli.main(["train", "--data", str(tmp_path / "d.h5"), "--epochs", "1", "--out", str(tmp_path / "run"),
                   "--arch", "shallow", "--init-from", str(tmp_path / "none.msgpack")])
    err = capsys.readouterr().err
    assert rc == 2 and "none.msgpack" in err and "not found" in err and len(err.strip().splitlines()) == 1
