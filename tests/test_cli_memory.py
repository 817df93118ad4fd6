"""Memory a run gives back between its stages (rigjax._cache.release_memory, turned on by ``rigjax
rig`` of one mesh): the lowered modules JAX keeps, the loaded exported kernels, the search's path
tables, glibc's free heap; results stay the same and executables are not compiled again."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax._src import pjit
from jax._src.interpreters import pxla

from rigjax import _cache, cli, penalties, pipeline
from rigjax.errors import RigError
from rigjax.procedural import make_biped

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def release_off(monkeypatch):
    """The switch as a process starts (off); restored after the test."""
    monkeypatch.setitem(_cache._RELEASE, "between_stages", False)


def test_release_drops_lowered_modules_and_keeps_executables():
    f = jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)
    xs = [np.linspace(0.0, 1.0, n) for n in (5, 7, 9)]
    before = [np.asarray(f(x)) for x in xs]
    assert pjit._pjit_lower.cache_info().currsize >= 3
    compiled = f._cache_size()
    _cache.release_memory()
    assert pjit._pjit_lower.cache_info().currsize == 0
    assert pxla._cached_lowering_to_hlo.cache_info().currsize == 0
    after = [np.asarray(f(x)) for x in xs]
    assert f._cache_size() == compiled  # the same executables answer: nothing was compiled again
    for a, b in zip(before, after, strict=True):
        assert a.tobytes() == b.tobytes()


def test_release_gives_the_lowered_modules_memory_back(tmp_path):
    """Eager ops of 60 shapes keep about 1.3 MB each (an MLIR context per lowered module); a
    release returns most of it to the system (measured in a fresh process)."""
    code = (
        "import jax.numpy as jnp, numpy as np\n"
        "from rigjax import _cache\n"
        "def rss():\n"
        "    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20\n"
        "(jnp.ones(3) * 2.0).block_until_ready()\n"
        "_cache.release_memory()\n"
        "r0 = rss()\n"
        "for n in range(4, 64):\n"
        "    (jnp.asarray(np.ones(n)) * 2.0).block_until_ready()\n"
        "grown = rss() - r0\n"
        "_cache.release_memory()\n"
        "print(grown, rss() - r0)\n"
    )
    env = {**os.environ, "RIGJAX_NO_CACHE": "1", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    grown, kept = map(float, r.stdout.split())
    assert grown > 40.0, grown  # the retention this release is for (about 80 MB)
    assert kept < 0.4 * grown, (grown, kept)


def test_release_reloads_exported_kernels_from_disk_with_the_same_result(tmp_path, monkeypatch):
    monkeypatch.setitem(_cache._AOT, "folder", tmp_path / "aot")
    monkeypatch.setattr(_cache, "_LOADED", {})
    kernel = jax.jit(lambda x, y: jnp.cumsum(jnp.exp(x)) @ y)
    args = (jnp.linspace(0.0, 1.0, 6), jnp.linspace(-1.0, 2.0, 6))
    first = np.asarray(_cache.exported_call("k", kernel, args))
    assert _cache._LOADED
    _cache.release_memory()
    assert not _cache._LOADED

    def no_export(*a, **k):
        raise AssertionError("exported again instead of loading from disk")

    monkeypatch.setattr(jax.export, "export", no_export)
    again = np.asarray(_cache.exported_call("k", kernel, args))
    assert again.tobytes() == first.tobytes()


def test_release_drops_the_search_path_tables_unless_told_not_to(monkeypatch):
    monkeypatch.setattr(penalties, "_PATHS", [("dist", "pred", 8, "arrays")])
    _cache.release_memory(search_tables=False)
    assert penalties._PATHS
    _cache.release_memory()
    assert penalties._PATHS == []


def test_stage_done_releases_only_when_turned_on(release_off, monkeypatch):
    calls = []
    monkeypatch.setattr(_cache, "release_memory", lambda **kw: calls.append(kw))
    _cache.stage_done("discrete")
    assert calls == []
    _cache.release_between_stages(True)
    _cache.stage_done("orient")  # the next template's orientation search reuses the tables
    _cache.stage_done("discrete")
    assert calls == [{"search_tables": False}, {"search_tables": True}]
    _cache.release_between_stages(False)
    _cache.stage_done("refine")
    assert len(calls) == 2


@pytest.mark.parametrize("batch", [False, True])
def test_rig_command_releases_for_one_mesh_only(batch, release_off, tmp_path, monkeypatch):
    """One mesh: nothing is needed after the rig. A batch rigs in this process (``--jobs 1``) and
    keeps what the next mesh reuses."""
    monkeypatch.setenv("RIGJAX_NO_CACHE", "1")  # leaves this process's JAX cache settings alone
    seen = []

    def stop(*args, **kwargs):
        seen.append(_cache._RELEASE["between_stages"])
        raise RigError("stopped here")

    monkeypatch.setattr(pipeline, "rig", stop)
    monkeypatch.setattr("rigjax.batch.rig_many", stop)
    meshes = []
    for name in ("a.obj", "b.obj")[: 1 + batch]:
        (tmp_path / name).write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        meshes.append(str(tmp_path / name))
    assert cli.main(["rig", *meshes, "--out", str(tmp_path / "out"), "-q"]) == 1
    assert seen == [not batch]


def test_a_rig_that_releases_between_stages_is_the_same_rig(release_off):
    """The whole pipeline with and without releasing: the same joints and weights, bit for bit."""
    mesh = make_biped().to_mesh()
    plain = pipeline.rig(mesh, "human")
    _cache.release_between_stages(True)
    lean = pipeline.rig(mesh, "human")
    assert lean.joints.tobytes() == plain.joints.tobytes()
    assert lean.weights.tobytes() == plain.weights.tobytes()


def test_rig_command_drops_every_executable_before_saving(release_off, tmp_path, monkeypatch):
    """Saving draws and writes with numpy only: the executables go before it (a lower peak)."""
    monkeypatch.setenv("RIGJAX_NO_CACHE", "1")
    events = []

    class FakeRig:
        report = {"verdict": {"status": "ok"}, "timings": {"total": 0.0}}
        skeleton = type("S", (), {"name": "human"})

        def save(self, out):
            events.append("save")
            return out

    monkeypatch.setattr(pipeline, "rig", lambda *a, **k: FakeRig())
    monkeypatch.setattr(_cache, "release_memory", lambda **kw: events.append(kw))
    (tmp_path / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert cli.main(["rig", str(tmp_path / "a.obj"), "--out", str(tmp_path / "out"), "-q"]) == 0
    assert events == [{"executables": True}, "save"]


def test_release_of_executables_keeps_results(release_off):
    f = jax.jit(lambda x: jnp.tanh(x) / 7.0)
    x = np.linspace(-2.0, 2.0, 11)
    before = np.asarray(f(x))
    _cache.release_memory(executables=True)
    assert f._cache_size() == 0  # compiled again on the next call
    assert np.asarray(f(x)).tobytes() == before.tobytes()
