"""gg.config (presets, dotted overrides, aliases) and gg.rundir (atomic writes, fingerprinted cache)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from gg.config import apply_overrides, parse_config, parse_value
from gg.rundir import RunDir, fingerprint, settings_diff, write_json
from gg.types import GGError


@dataclasses.dataclass(frozen=True)
class Inner:
    lr: float = 1e-3
    crop: int = 120


@dataclasses.dataclass(frozen=True)
class Cfg:
    out: str = "runs/x"
    seed: int = 0
    ship: bool = False
    cameras: tuple[tuple[str, float], ...] = (("thesis", 1.5),)
    refs: tuple[float, ...] = (0.0, 1.0)
    limit: int | None = None
    train: Inner = Inner()


PRESETS = {"full": {}, "ci": {"out": "runs/ci", "train.crop": 72, "refs": [0.0]}}


def parse(*argv):
    return parse_config(Cfg, PRESETS, list(argv), aliases={"out": "out", "crop": "train.crop"})[0]


def test_defaults_presets_and_order_of_overrides():
    assert parse() == Cfg()
    ci = parse("--preset", "ci")
    assert (ci.out, ci.train.crop, ci.refs, ci.train.lr) == ("runs/ci", 72, (0.0,), 1e-3)
    # preset, then --set in order, then aliases
    cfg = parse("--preset", "ci", "--set", "train.crop=96", "--set", "train.crop=48", "--crop", "24")
    assert cfg.train.crop == 24
    assert parse("--set", "out=a", "--out", "b").out == "b"


def test_values_parse_by_field_type():
    cfg = parse("--set", "seed=3", "--set", "ship=yes", "--set", "refs=0.5, 2", "--set", "limit=none",
                "--set", 'cameras=[["close", 0.5], ["thesis", 1.5]]', "--set", "train.lr=0.01")
    assert cfg.seed == 3 and cfg.ship is True and cfg.refs == (0.5, 2.0) and cfg.limit is None
    assert cfg.cameras == (("close", 0.5), ("thesis", 1.5)) and cfg.train.lr == 0.01
    assert parse("--set", "limit=7").limit == 7
    assert parse_value("0", bool) is False


@pytest.mark.parametrize("argv, match", [
    (("--set", "sed=1"), "unknown config field 'sed'"),
    (("--set", "train.cropp=1"), "unknown config field 'train.cropp'"),
    (("--set", "seed=one"), "seed must be an int"),
    (("--set", "ship=maybe"), "ship must be true or false"),
    (("--set", "seed"), "KEY=VALUE"),
    (("--set", "out.x=1"), "not a field of a nested config"),
    (("--set", "cameras=[1"), "not a JSON list"),
])
def test_bad_overrides_name_the_field(argv, match):
    with pytest.raises(GGError, match=match):
        parse(*argv)


def test_unknown_preset_exits_2():
    with pytest.raises(SystemExit) as e:
        parse("--preset", "nope")
    assert e.value.code == 2


def test_apply_overrides_nested_mapping():
    cfg = apply_overrides(Cfg(), {"train": {"crop": 12}, "seed": 5})
    assert cfg.train == Inner(crop=12) and cfg.seed == 5


def test_rundir_cache_and_atomic_files(tmp_path):
    run = RunDir(tmp_path / "r", command="python x.py")
    ident = {"model": "ggcnn", "scenes": "abc"}
    assert run.cached("cells/a.json", ident) is None
    run.store("cells/a.json", ident, {"top1": [True, False]})
    assert run.cached("cells/a.json", ident) == {"top1": [True, False]}
    assert run.cached("cells/a.json", {**ident, "scenes": "abd"}) is None  # another input: recompute
    (tmp_path / "r" / "cells" / "b.json").write_text("{half")
    assert run.cached("cells/b.json", ident) is None  # corrupt: recompute
    run.write_json("out.json", {"x": 1})
    assert json.loads((tmp_path / "r" / "out.json").read_text()) == {"x": 1}
    assert not [p for p in (tmp_path / "r").rglob("*") if p.name.startswith(".")]  # no temporary left
    assert fingerprint({"a": 1, "b": 2}) == fingerprint({"b": 2, "a": 1})
    prov = run.provenance()
    assert prov["command"] == "python x.py" and prov["commit"] and "CPU" in prov["machine"]
    with pytest.raises(GGError, match="ident"):
        run.store("c.json", "not a dict", 1)


def test_settings_diff_names_the_differing_nested_keys():
    old = {"backend": "c", "knobs": {"k": 5, "threshold": 0.2}, "gone": 1, "camera": {"fov": 40}}
    new = {"backend": "mjx", "knobs": {"k": 3, "threshold": 0.2, "tta": True}, "camera": [40]}
    assert settings_diff(old, new) == ["backend", "camera", "gone", "knobs.k", "knobs.tta"]
    assert settings_diff(old, old) == [] and settings_diff(1, 2) == ["settings"]
    assert settings_diff({"a": 1}, {"a": 2}, prefix="cfg") == ["cfg.a"]


def test_write_json_ends_as_asked(tmp_path):
    assert write_json(tmp_path / "a" / "x.json", {"b": [1]}).read_bytes() == b'{\n "b": [\n  1\n ]\n}\n'
    assert write_json(tmp_path / "y.json", {"b": 1}, indent=None, newline=False).read_bytes() == b'{"b": 1}'


def test_alias_of_a_tuple_takes_several_values_and_a_bool_alias_may_be_bare():
    def go(*argv):
        return parse_config(Cfg, PRESETS, list(argv), aliases={"refs": "refs", "ship": "ship", "cameras": "cameras"})[0]

    assert go("--refs", "0.5", "2").refs == (0.5, 2.0)
    assert go("--refs", "0.5,2").refs == (0.5, 2.0)
    assert go("--ship").ship is True and go("--ship", "no").ship is False and go().ship is False
    # a tuple of tuples keeps one JSON value
    assert go("--cameras", '[["close", 0.5]]').cameras == (("close", 0.5),)
    with pytest.raises(GGError, match="refs"):
        go("--refs", "0.5", "x")
