"""Methods and learners as plugins: the built-ins load through dio-bench's own entry points,
a plugin's load the same way, say where they come from, and enter the trial id."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest

from dio_bench import algorithms, methods, plugins
from dio_bench.errors import DioError


def test_the_built_ins_load_through_the_entry_points():
    for group, registry, module in ((methods.GROUP, methods.registry(), methods),
                                    (algorithms.GROUP, algorithms.registry(), algorithms)):
        eps = {ep.name: ep for ep in metadata.entry_points(group=group)}
        assert set(registry) <= set(eps), f"{group}: a built-in is not an entry point"
        for name, obj in registry.items():
            loaded = eps[name].load()
            assert (isinstance(obj, loaded) if isinstance(loaded, type) else obj == loaded)
            assert eps[name].dist.metadata["Name"] == "dio-bench"
            assert module.source(name).builtin


class _Dist:
    def __init__(self, name, version):
        self.metadata, self.version = {"Name": name}, version


class _EntryPoint:
    def __init__(self, name, obj, dist=("dio-bench-mymethod", "0.3.1")):
        self.name, self._obj, self.dist = name, obj, _Dist(*dist)

    def load(self):
        if isinstance(self._obj, Exception):
            raise self._obj
        return self._obj


class Wary(methods.Penalty):
    """A plugin's method: the penalty, registered from another package."""

    name = "wary"


def _with(monkeypatch, group, *extra):
    real = metadata.entry_points

    def entry_points(group=None, **kw):
        if group not in {g for g, _ in extra}:  # anyone else's lookup (fsspec's ...) unchanged
            return real(**kw) if group is None else real(group=group, **kw)
        return list(real(group=group, **kw)) + [ep for g, ep in extra if g == group]

    monkeypatch.setattr(plugins.metadata, "entry_points", entry_points)
    for registry in (methods.REGISTRY, algorithms.REGISTRY):
        registry.reset()
        monkeypatch.setattr(registry, "_loaded", None)  # and loaded afresh after the test


def test_a_plugin_method_is_listed_with_its_package_and_enters_the_id(monkeypatch):
    from dio_bench.experiments import plan

    _with(monkeypatch, methods.GROUP, (methods.GROUP, _EntryPoint("wary", Wary)))
    assert str(methods.source("wary")) == "dio-bench-mymethod 0.3.1"
    assert not methods.source("wary").builtin and methods.source("penalty").builtin
    [none, wary] = plan("gridworld-intermediate", alphas=[0, 64], methods=["wary"], seeds=1,
                        budget="smoke")
    record = wary.identity()["method"]
    assert record["plugin"]["package"] == "dio-bench-mymethod"
    assert record["plugin"]["version"] == "0.3.1" and len(record["plugin"]["shapes"]) == 64
    assert "plugin" not in none.identity()["method"]  # the built-ins' ids are as they were


@pytest.mark.parametrize("obj, match", [
    (ImportError("no module named mymethod"), "cannot be loaded: ImportError"),
    (object(), "is not a Method named 'broken'"),
])
def test_a_broken_plugin_is_one_line(monkeypatch, obj, match):
    _with(monkeypatch, methods.GROUP, (methods.GROUP, _EntryPoint("broken", obj)))
    with pytest.raises(DioError, match=match):
        methods.registry()


def test_a_plugin_cannot_take_a_built_in_name(monkeypatch):
    _with(monkeypatch, methods.GROUP, (methods.GROUP, _EntryPoint("dio", methods.DIO)))
    with pytest.raises(DioError, match="'dio' is registered by dio-bench"):
        methods.registry()


def test_a_plugin_learner_reads_its_own_table(monkeypatch):
    mine = algorithms.Algorithm("ppo2", "stable_baselines3:PPO",
                                table_package="dio_bench.hyperparams")
    _with(monkeypatch, algorithms.GROUP, (algorithms.GROUP, _EntryPoint("ppo2", mine)))
    assert "ppo2" in algorithms.registry() and not algorithms.source("ppo2").builtin
    with pytest.raises(DioError, match="no hyperparameter table ppo2.yml"):
        algorithms.table("ppo2")


def test_a_learner_s_shapes_are_files_beside_its_class_module():
    """A learner entry is data (an Algorithm): what shapes its numbers lies beside the module
    of the class it names, not beside dio_bench/algorithms.py."""
    import json as json_module

    entry = algorithms.Algorithm("decoding", "json:JSONDecoder", shapes=("decoder.py",))
    assert entry.source_file() == json_module.__file__
    expected = __import__("hashlib").sha256(
        b"decoder.py\0" + (Path(json_module.__file__).parent / "decoder.py").read_bytes())
    assert plugins.shaping_hash(entry) == expected.hexdigest()
    with pytest.raises(DioError, match="declares nothere.py"):
        plugins.shaping_hash(algorithms.Algorithm("x", "json:JSONDecoder", shapes=("nothere.py",)))
