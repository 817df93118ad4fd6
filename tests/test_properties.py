"""Property-based tests of the promise: a typed error or a valid result, never a traceback, a NaN,
partial output or a modified input. Example counts are bounded so CI stays short."""

import hashlib
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigjax import cli, params, procedural
from rigjax.errors import ConfigError, MeshError, MotionError, RigError, SkeletonError
from rigjax.mesh import mesh_from_arrays
from rigjax.motion import load_motion
from rigjax.skeleton import load_skeleton, skeleton_from_dict

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(
    max_examples=6, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

_scalars = st.one_of(
    st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.text(max_size=8), st.lists(st.floats(-10, 10), max_size=10),
)


def _option_tables():
    """Mostly real section and key names (so values get checked), some misspelled."""
    opts = params.default_options()
    sections = list(params._STAGES) + ["discrete", "embeding", "fields"]

    def keys(section):
        obj = getattr(opts, section, None)
        real = [f for f in (obj.__dataclass_fields__ if obj is not None else {})]
        return st.sampled_from(real + ["weights", "tolerence", "beam"])

    return st.dictionaries(
        st.sampled_from(sections),
        st.one_of(
            st.sampled_from(sections).flatmap(lambda s: st.dictionaries(keys(s), _scalars, max_size=3)),
            _scalars,
        ),
        max_size=3,
    )


@FAST
@given(_option_tables())
def test_any_options_table_is_valid_or_a_config_error(table):
    try:
        o = params.options_from_dict(table)
    except ConfigError as e:
        assert "\n" not in str(e)
        return
    # Accepted: every number it holds is finite.
    for section in params._STAGES:
        for v in params.as_dict(getattr(o, section)).values():
            if isinstance(v, float):
                assert math.isfinite(v)
    assert all(math.isfinite(w) and w >= 0 for w in o.weights.discrete + o.weights.refine)


_coords = st.one_of(st.floats(-1e7, 1e7), st.sampled_from([math.nan, math.inf, -math.inf]))


@FAST
@given(
    st.lists(st.tuples(_coords, _coords, _coords), min_size=0, max_size=12),
    st.lists(st.tuples(*[st.integers(-2, 14)] * 3), min_size=0, max_size=16),
)
def test_any_arrays_give_a_mesh_or_a_mesh_error(V, F):
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    V0, F0 = V.copy(), F.copy()
    try:
        m = mesh_from_arrays(V, F)
    except MeshError as e:
        assert "\n" not in str(e)
    else:
        assert np.all(np.isfinite(m.vertices)) and len(m.faces) > 0
        assert m.vertices.min() >= -1e-9 and m.vertices.max() <= 1 + 1e-9
        assert m.faces.min() >= 0 and m.faces.max() < m.n_vertices
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


_names = st.sampled_from(["root", "a", "b", "c", "lleg", "rleg", ""])


@FAST
@given(
    st.lists(
        st.fixed_dictionaries(
            {
                "name": _names,
                "position": st.lists(st.one_of(st.floats(-2, 2), st.just(math.nan)), min_size=0, max_size=4),
            },
            optional={"parent": _names},
        ),
        min_size=0, max_size=5,
    ),
    st.lists(st.lists(_names, min_size=0, max_size=3), max_size=2),
    st.lists(_names, max_size=2),
    st.one_of(st.none(), st.floats(-1, 2), st.just(math.nan)),
)
def test_any_template_is_a_skeleton_or_a_skeleton_error(joints, symmetric, feet, scale):
    data = {"name": "prop", "joints": joints, "symmetric": symmetric, "feet": feet}
    if scale is not None:
        data["scale"] = scale
    try:
        s = skeleton_from_dict(data, source="prop.toml")
    except SkeletonError as e:
        assert str(e).startswith("prop.toml") and "\n" not in str(e)
    else:
        assert s.n_joints >= 1 and np.all(np.isfinite(s.positions))


@FAST
@given(st.binary(max_size=400), st.sampled_from([".txt", ".bvh"]))
def test_any_motion_bytes_give_a_motion_or_a_motion_error(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("motion") / f"m{suffix}"
    path.write_bytes(data)
    human = load_skeleton("human")
    try:
        mo = load_motion(path, rest_joints=human.scaled_positions, names=human.names, parents=human.parents)
    except (MotionError, RigError) as e:
        assert "\n" not in str(e)
    else:
        assert np.all(np.isfinite(np.asarray(mo.rotations)))
    assert path.read_bytes() == data


def _write_obj(path, V, F):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
@SLOW
@given(
    seed=st.integers(0, 50),
    scale=st.sampled_from([1e-3, 1.0, 1e4]),
    offset=st.sampled_from([0.0, 1e5]),
    corruption=st.sampled_from(["none", "truncate", "nan", "garbage_line", "stray_vertex"]),
)
def test_the_command_keeps_its_promise(tmp_path_factory, capsys, seed, scale, offset, corruption):
    """``rigjax rig`` on perturbed character files: exit 0 (or 3 for a doubtful rig with --strict) with a
    complete folder, or exit 1 with one line and no folder; never an internal error; input untouched."""
    d = tmp_path_factory.mktemp("cli")
    ch = procedural.make_biped(seed=seed)
    V = ch.vertices * scale + offset
    mesh = d / "c.obj"
    _write_obj(mesh, V, ch.faces)
    text = mesh.read_text()
    if corruption == "truncate":
        text = text[: len(text) // 2]
    elif corruption == "nan":
        text = text.replace("v ", "v nan ", 1)
    elif corruption == "garbage_line":
        text = "xyz 1 2 \x00\n" + text
    elif corruption == "stray_vertex":
        text = f"v {1e6 * scale:.17g} 0 0\n" + text  # unreferenced: must not move the rig
    mesh.write_text(text)
    before = hashlib.sha256(mesh.read_bytes()).hexdigest()
    out = d / "out"
    rc = cli.main(["rig", str(mesh), "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc in (0, 1, 3), err
    if rc == 1:
        assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, err
        assert not out.exists()
    else:
        for name in ("skeleton.out", "attachment.out", "rig.glb", "report.json"):
            assert (out / name).is_file()
        w = np.loadtxt(out / "attachment.out", ndmin=2)
        assert np.all(np.isfinite(w)) and np.allclose(w.sum(1), 1, atol=2e-3)  # 4 decimals per entry
    assert not list(d.glob(".rigjax-tmp-*"))
    assert hashlib.sha256(mesh.read_bytes()).hexdigest() == before
