"""Ahead-of-time exported kernels (rigjax._cache.exported_call): same results as the jitted
function, reused from disk by a new process, keyed by shapes and static arguments."""

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rigjax import _cache, refine, skeleton, spheres
from rigjax.params import default_options
from rigjax.procedural import make_biped
from rigjax.search import discrete_embed

pytest.importorskip("flatbuffers")  # jax.export's serialization (an optional package, not rigjax)


@dataclass(frozen=True)
class Cfg:
    steps: int
    scale: float


@partial(jax.jit, static_argnames=("cfg",))
def kernel(x, pair, cfg):
    """A while loop over a pytree argument, shaped by a static dataclass."""
    a, b = pair["a"], pair["b"]

    def body(state):
        i, y = state
        return i + 1, jnp.sin(y * cfg.scale) @ a + b

    return jax.lax.while_loop(lambda s: s[0] < cfg.steps, body, (0, x))[1], jnp.sum(a)


def _args(n=4, seed=0):
    rng = np.random.default_rng(seed)
    return (jnp.asarray(rng.normal(size=(3, n))),
            {"a": jnp.asarray(rng.normal(size=(n, n))), "b": jnp.asarray(rng.normal(size=n))})


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setitem(_cache._AOT, "folder", tmp_path / "aot")
    monkeypatch.setattr(_cache, "_LOADED", {})
    return tmp_path / "aot"


def _new_process(monkeypatch):
    """What a new process has: nothing loaded, and (to prove the disk is read) no exporting."""
    monkeypatch.setattr(_cache, "_LOADED", {})

    def no_export(*a, **k):
        raise AssertionError("exported again instead of loading from disk")

    monkeypatch.setattr(jax.export, "export", no_export)


def test_exported_call_matches_jit_and_is_reused_from_disk(store, monkeypatch):
    args, cfg = _args(), Cfg(steps=5, scale=0.7)
    want = kernel(*args, cfg=cfg)
    got = _cache.exported_call("kernel", kernel, args, {"cfg": cfg})
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)
    files = sorted(store.iterdir())
    assert len(files) == 1 and files[0].name.startswith("kernel-") and files[0].suffix == ".jaxexport"
    _new_process(monkeypatch)
    again = _cache.exported_call("kernel", kernel, args, {"cfg": cfg})
    jax.tree_util.tree_map(np.testing.assert_array_equal, again, want)
    assert sorted(store.iterdir()) == files


def test_shapes_and_static_values_have_their_own_exports(store):
    cfg = Cfg(steps=3, scale=1.0)
    for args, c in ((_args(4), cfg), (_args(5), cfg), (_args(4), Cfg(steps=4, scale=1.0)),
                    (_args(4, seed=1), cfg)):  # new values, same shapes: no new export
        got = _cache.exported_call("kernel", kernel, args, {"cfg": c})
        jax.tree_util.tree_map(np.testing.assert_array_equal, got, kernel(*args, cfg=c))
    assert len(list(store.iterdir())) == 3
    x32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), _args(4))
    got = _cache.exported_call("kernel", kernel, x32, {"cfg": cfg})
    assert got[0].dtype == jnp.float32 and len(list(store.iterdir())) == 4


def test_an_unreadable_export_is_made_again(store, monkeypatch):
    args, cfg = _args(), Cfg(steps=2, scale=0.5)
    _cache.exported_call("kernel", kernel, args, {"cfg": cfg})
    (path,) = store.iterdir()
    path.write_bytes(b"not an export")
    monkeypatch.setattr(_cache, "_LOADED", {})
    got = _cache.exported_call("kernel", kernel, args, {"cfg": cfg})
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, kernel(*args, cfg=cfg))
    _new_process(monkeypatch)  # the file was rewritten: it loads now
    _cache.exported_call("kernel", kernel, args, {"cfg": cfg})


def test_a_kernel_that_cannot_be_exported_runs_plainly(store, monkeypatch):
    def cannot(*a, **k):
        raise NotImplementedError("this kernel has no export")

    monkeypatch.setattr(jax.export, "export", cannot)
    args, cfg = _args(), Cfg(steps=2, scale=0.5)
    got = _cache.exported_call("kernel", kernel, args, {"cfg": cfg})
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, kernel(*args, cfg=cfg))
    assert not store.exists() or not list(store.iterdir())


def test_off_calls_the_function_itself(tmp_path, monkeypatch):
    monkeypatch.setitem(_cache._AOT, "folder", None)
    calls = []

    def fn(x, *, k):
        calls.append(k)
        return x * k

    assert _cache.exported_call("fn", fn, (np.ones(2),), {"k": 3}).tolist() == [3.0, 3.0]
    assert calls == [3] and not _cache.aot_enabled()


def test_refinement_through_the_store_is_the_same_computation(store, monkeypatch):
    """The one kernel that uses the store today: refine_embedding gives the same joints and report."""
    disc = spheres.discretize(make_biped(seed=0, segments=16).to_mesh())
    skel = skeleton.load_skeleton("human")
    weights = np.asarray(default_options().weights.discrete)
    emb = discrete_embed(disc.graph, skeleton.reduce_skeleton(skel), weights)
    args = (np.asarray(emb.joints), skel, disc.field, np.asarray(disc.medial.centres))
    monkeypatch.setitem(_cache._AOT, "folder", None)
    want_j, want_rep = refine.refine_embedding(*args)
    monkeypatch.setitem(_cache._AOT, "folder", store)
    got_j, got_rep = refine.refine_embedding(*args)
    assert [p.name.split("-")[0] for p in store.iterdir()] == ["refine"]
    np.testing.assert_array_equal(got_j, want_j)
    assert got_rep == want_rep
