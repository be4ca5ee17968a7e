"""gg.sim.colliders' install is explicit and reversible: uninstall gives MJX its own table back."""

from __future__ import annotations

import pytest

from gg.sim import colliders

pytest.importorskip("mujoco.mjx")


def _table():
    from mujoco.mjx._src import collision_driver

    return collision_driver._COLLISION_FUNC  # the private table install() patches


def _mesh_keys():
    from mujoco.mjx._src.types import GeomType

    return [(GeomType.SPHERE, GeomType.MESH), (GeomType.BOX, GeomType.MESH), (GeomType.PLANE, GeomType.MESH)]


@pytest.fixture
def stock_table(monkeypatch):
    """MJX's table with gg's colliders out (as a fresh process has it); put back as found afterwards."""
    monkeypatch.delenv("GG_STOCK_MJX_COLLIDERS", raising=False)
    was = colliders.is_installed()
    colliders.uninstall()
    before = dict(_table())
    yield before
    if was:
        colliders.install()


def test_uninstall_restores_mjx_table(stock_table):
    colliders.install()
    colliders.install()  # idempotent: a second install must not record gg's colliders as "MJX's"
    table = _table()
    assert colliders.is_installed()
    for k in _mesh_keys():
        assert table[k] is colliders._INSTALLED[k]
        assert stock_table.get(k) is not table[k]
    colliders.uninstall()
    colliders.uninstall()  # idempotent
    assert not colliders.is_installed()
    assert dict(_table()) == stock_table  # every entry, MJX's own objects, nothing added or lost
    assert all(_table().get(k) is stock_table.get(k) for k in _mesh_keys())


def test_installed_context_is_scoped(stock_table):
    with colliders.installed():
        assert all(_table()[k] is colliders._INSTALLED[k] for k in _mesh_keys())
        with colliders.installed():  # nested: the outer block's install survives the inner exit
            pass
        assert colliders.is_installed()
    assert dict(_table()) == stock_table


def test_stock_environment_variable_installs_nothing(stock_table, monkeypatch):
    monkeypatch.setenv("GG_STOCK_MJX_COLLIDERS", "1")
    colliders.install()
    assert not colliders.is_installed() and dict(_table()) == stock_table


def test_mjx_runner_installs_before_tracing(stock_table, monkeypatch):
    from gg.sim import mjx_runner, trials

    r = mjx_runner.MjxRunner(trials.DEFAULT_PROTOCOL, trials.DEFAULT_GRIPPER, trials.DEFAULT_WORLD)
    assert not colliders.is_installed()  # building a runner patches nothing

    class Installed(Exception):
        pass

    def install():
        raise Installed

    monkeypatch.setattr(colliders, "install", install)
    with pytest.raises(Installed):  # the first thing a run does, before any model or trace
        r.results(None, None, None, None, None)
