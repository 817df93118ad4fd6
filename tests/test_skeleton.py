import dataclasses
import re

import numpy as np
import pytest
from conftest import require_shared

from rigjax import SkeletonError, load_skeleton, reduce_skeleton
from rigjax.params import SkeletonParams, default_options
from rigjax.skeleton import BUILTIN_SKELETONS, skeleton_from_dict

_NAMES = {"human": "Human", "quadruped": "Quad", "horse": "Horse", "centaur": "Centaur"}


def _parse_reference(text: str) -> dict:
    out, cur, mode = {}, None, None
    for line in text.splitlines():
        m = re.match(r"== (\w+):", line)
        if m:
            cur = out.setdefault(m.group(1), {"full": [], "comp": []})
            continue
        if line.startswith("full:"):
            mode = "full"
            continue
        if line.startswith("compressed:"):
            mode = "comp"
            continue
        if cur is None or not line.strip():
            continue
        nums = re.findall(r"-?\d+\.?\d*", line)
        cur[mode].append([float(x) for x in nums])
    return out


@pytest.mark.parametrize("name", BUILTIN_SKELETONS)
def test_reduced_matches_pinocchio(name):
    ref = _parse_reference(
        require_shared("reference", "pinocchio", "builtin_skeletons_compressed.txt").read_text()
    )[_NAMES[name]]
    skel = load_skeleton(name)
    red = reduce_skeleton(skel)
    full = np.array(ref["full"])
    comp = np.array(ref["comp"])
    assert skel.n_joints == len(full)
    np.testing.assert_array_equal(skel.parents, full[:, 1].astype(int))
    sym = full[:, 2].astype(int)
    if name == "centaur":
        sym[0] = -1  # the original's auto-inserted bogus pair; not reproduced on purpose
    np.testing.assert_array_equal(skel.symmetric, sym)
    np.testing.assert_allclose(skel.scaled_positions, full[:, 3:6], atol=6e-5)
    np.testing.assert_array_equal(red.f_to_c, full[:, 6].astype(int))
    np.testing.assert_allclose(red.fraction[1:], full[1:, 7], atol=6e-5)
    np.testing.assert_array_equal(red.c_to_f, comp[:, 1].astype(int))
    np.testing.assert_array_equal(red.c_parent, comp[:, 2].astype(int))
    csym = comp[:, 3].astype(int)
    if name == "centaur":
        csym[0] = -1
    np.testing.assert_array_equal(red.c_sym, csym)
    np.testing.assert_array_equal(red.c_feet, comp[:, 4].astype(bool))
    np.testing.assert_array_equal(red.c_fat, comp[:, 5].astype(bool))
    np.testing.assert_allclose(red.c_length, comp[:, 6], atol=6e-5)


def test_human_chains_and_leaves():
    red = reduce_skeleton(load_skeleton("human"))
    assert red.chains[3] == (7, 6, 5, 4)  # lfoot chain up to hips
    assert red.is_leaf == (False, False, True, True, True, True, True)


def _base():
    return {
        "joints": [
            {"name": "root", "position": [0, 0, 0]},
            {"name": "a", "position": [-1, 0, 0], "parent": "root"},
            {"name": "b", "position": [1, 0, 0], "parent": "root"},
        ],
        "symmetric": [["a", "b"]],
        "feet": ["a"],
        "fat": ["root"],
        "scale": 0.5,
    }


def test_user_template_sets_every_attribute():
    s = skeleton_from_dict(_base(), "mine.toml")
    assert s.symmetric == (-1, -1, 1) and s.feet == (False, True, False) and s.fat[0]
    assert s.scale == 0.5


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["joints"][1].update(parent="nope"), "unknown parent 'nope'"),
        (lambda d: (d["joints"][1].update(parent="b"), d["joints"][2].update(parent="a")), "cycle"),
        (lambda d: d["joints"][1].pop("parent"), "two roots"),
        (lambda d: d["joints"][2].update(name="a"), "duplicate joint name 'a'"),
        (lambda d: d.update(symmetric=[["a", "c"]]), "no joint named 'c'"),
        (lambda d: d["joints"][1].update(position=[float("nan"), 0, 0]), "not finite"),
        (lambda d: d.update(feet=["zz"]), "'zz'"),
        (lambda d: d.update(joints=d["joints"][:1]), "a template needs at least 2 joints"),
        (lambda d: [j.update(position=[0.5, 0, 0]) for j in d["joints"]], "all joints are at one position"),
    ],
)
def test_validation_errors(mutate, message):
    d = _base()
    mutate(d)
    with pytest.raises(SkeletonError, match=re.escape(message)) as e:
        skeleton_from_dict(d, "mine.toml")
    assert "mine.toml" in str(e.value)


def test_skeleton_params_scale_templates_without_one(tmp_path):
    """``default_scale`` applies to a template with no ``scale`` (the built-ins), not to one with."""
    d = _base()
    del d["scale"]
    assert skeleton_from_dict(d).scale == default_options().skeleton.default_scale
    assert skeleton_from_dict(d, params=SkeletonParams(default_scale=0.2)).scale == 0.2
    assert skeleton_from_dict(_base(), params=SkeletonParams(default_scale=0.2)).scale == 0.5
    human = load_skeleton("human")
    small = load_skeleton("human", params=SkeletonParams(default_scale=0.7))
    assert human.scale == default_options().skeleton.default_scale and small.scale == 0.7
    np.testing.assert_allclose(small.scaled_positions, human.positions * 0.7)
    path = tmp_path / "mine.toml"
    path.write_text(
        'joints = [{name = "r", position = [0, 0, 0]}, {name = "c", position = [0, 1, 0], parent = "r"}]\n'
    )
    assert load_skeleton(path, params=SkeletonParams(default_scale=0.25)).scale == 0.25


def test_one_joint_template_file_is_a_skeleton_error(tmp_path):
    path = tmp_path / "lonely.toml"
    path.write_text('name = "lonely"\n[[joints]]\nname = "root"\nposition = [0.0, 0.0, 0.0]\n')
    with pytest.raises(SkeletonError, match=r"lonely\.toml: a template needs at least 2 joints") as e:
        load_skeleton(path)
    assert "\n" not in str(e.value)
    human = load_skeleton("human")
    one = dataclasses.replace(human, names=human.names[:1], parents=(-1,), positions=human.positions[:1])
    with pytest.raises(SkeletonError, match="at least 2 joints"):
        load_skeleton(one)


def test_unknown_builtin_and_missing_file(tmp_path):
    with pytest.raises(SkeletonError, match="unknown skeleton"):
        load_skeleton("octopus")
    with pytest.raises(SkeletonError, match="no such configuration file"):
        load_skeleton(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("joints = [ {")
    with pytest.raises(SkeletonError, match="bad.toml"):
        load_skeleton(bad)
