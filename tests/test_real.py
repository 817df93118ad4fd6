"""Real game characters (issue 11): separate parts joined into one sphere graph, far parts kept out,
and the correspondences of the rigged_more dev models."""

import dataclasses
import functools
import tomllib

import numpy as np
import pytest
from conftest import SHARED, require_shared

from rigjax._config import packaged
from rigjax.evaluate import end_errors, load_ground_truth, rigged_corpus
from rigjax.graph import graph_from_edges
from rigjax.mesh import mesh_from_arrays
from rigjax.params import default_options
from rigjax.procedural import make_capsule, make_sphere, make_two_spheres
from rigjax.search import candidate_sites, fat_vertices
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import (
    _labels,
    bridge_components,
    discretize,
    join_parts,
    mirror_plane_x,
    small_components,
)

OPTS = default_options()
ORIGINAL = dataclasses.replace(
    OPTS.spheres, bridge_radius_factor=1.0, bridge_gap=0.0, drop_component_fraction=0.0
)


@functools.cache
def _disc(kind: str, distance: float):
    """Unjoined discretization of two unit spheres (or a capsule and a small sphere) ``distance`` apart."""
    if kind == "spheres":
        V, F = make_two_spheres(1.0, distance, subdivisions=3)
    else:  # a capsule (length 2, radius 0.5, along y) and a sphere of radius 0.15 beside its top
        Vc, Fc = make_capsule(2.0, 0.5, 24)
        Vs, Fs = make_sphere(0.15, 2, (distance, 1.0, 0.0))
        V, F = np.concatenate([Vc, Vs]), np.concatenate([Fc, Fs + len(Vc)])
    return discretize(mesh_from_arrays(V, F), spheres=ORIGINAL)


def _components(disc, params):
    _, g, info = join_parts(disc.spheres, disc.graph, disc.field, params)
    return int(_labels(g.n, g.edges).max() + 1), info


@pytest.mark.parametrize("distance", [2.0, 2.04])
def test_touching_or_near_spheres_become_one_component(distance):
    # Tangent (gap 0) or 2% of a radius apart: the original graph has two components, joined has one.
    disc = _disc("spheres", distance)
    assert disc.counts["graph_components"] == 2 and disc.counts["bridges"] == 0
    n, info = _components(disc, OPTS.spheres)
    assert n == 1 and info["bridges"] == 1 and info["components_before"] == 2
    # The bridge is the pair with the smallest gap between sphere surfaces (brute force over pairs).
    g = disc.graph
    lab = _labels(g.n, g.edges)
    b = bridge_components(g, disc.field, OPTS.spheres)[0]
    i, j = np.nonzero(lab[:, None] != lab[None, :])
    gap = np.linalg.norm(g.centres[i] - g.centres[j], axis=1) - g.radii[i] - g.radii[j]
    best = gap.min()
    mine = np.linalg.norm(g.centres[b[0]] - g.centres[b[1]]) - g.radii[b].sum()
    assert mine == pytest.approx(best, abs=1e-12) or mine <= best + 1e-9


def test_far_part_stays_separate():
    # Half a radius of open air between the spheres: the centre distance passes the radius factor,
    # but the segment leaves the volume far more than bridge_gap / 2.
    disc = _disc("spheres", 2.5)
    sp, g = OPTS.spheres, disc.graph
    lab = _labels(g.n, g.edges)
    d = np.linalg.norm(g.centres[:, None] - g.centres[None], axis=2)
    reach = (g.radii[:, None] + g.radii[None]) * sp.bridge_radius_factor + sp.bridge_gap
    assert (d < reach)[lab[:, None] != lab[None]].any()
    n, info = _components(disc, sp)
    assert n == 2 and info["bridges"] == 0


def test_accessory_beside_the_body_is_not_bridged_and_tiny_parts_drop():
    # A small sphere a quarter of the body's radius away from the capsule's side.
    disc = _disc("accessory", 0.5 + 0.12 + 0.15)
    n, info = _components(disc, OPTS.spheres)
    assert disc.counts["graph_components"] == 2 and info["bridges"] == 0
    # Its volume is ~1% of the capsule's: dropped with a 2% threshold, kept with 0.1%.
    drop = dataclasses.replace(OPTS.spheres, drop_component_fraction=0.02)
    keep = dataclasses.replace(OPTS.spheres, drop_component_fraction=0.001)
    s, g, info = join_parts(disc.spheres, disc.graph, disc.field, drop)
    assert info["dropped_spheres"] > 0 and g.n == len(s) == disc.graph.n - info["dropped_spheres"]
    assert _labels(g.n, g.edges).max() == 0
    assert np.all(s.centres[:, 0] < disc.spheres.centres[:, 0].max())  # the accessory's spheres went
    assert not small_components(disc.graph, keep).any()


def test_small_components_by_volume():
    # Brute force: component volumes sum r^3, threshold relative to the largest.
    C = np.array([[0, 0, 0], [0.1, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    r = np.array([0.1, 0.1, 0.05, 0.08])
    g = graph_from_edges(C, r, [[0, 1]])
    p = dataclasses.replace(OPTS.spheres, drop_component_fraction=0.2)
    # volumes: 2e-3, 1.25e-4 (6%), 5.12e-4 (26%)
    assert small_components(g, p).tolist() == [False, False, True, False]


def test_original_params_reproduce_the_original_graph():
    disc = _disc("spheres", 2.0)
    s, g, info = join_parts(disc.spheres, disc.graph, disc.field, ORIGINAL)
    assert info == {"bridges": 0, "dropped_spheres": 0, "components_before": 2}
    assert g is disc.graph and s is disc.spheres


# ----------------------------------------------------------------------------- correspondences

MORE = [p for p in sorted(packaged("correspondence").glob("*.toml"))
        if tomllib.loads(p.read_text()).get("corpus") == "rigged_more"]


def test_rigged_more_correspondences(monkeypatch):
    require_shared("corpus", "rigged_more")
    assert len(MORE) == 24
    for path in MORE:
        cfg = tomllib.loads(path.read_text())
        assert cfg["model"] == path.stem and cfg["gt_skeleton"].startswith(path.stem + "/")
        gt = load_ground_truth(path.stem, rigged_corpus(SHARED, name=cfg["corpus"]))
        assert gt.mesh_path.parent.parent.name == "rigged_more"
        names = load_skeleton(gt.template).names
        assert set(cfg["joints"]) <= set(names), path.stem
        mapped = {k: v for k, v in gt.correspondence.items() if v}
        assert set(mapped.values()) <= set(gt.all_names), path.stem
        # Upright and facing +z after the input rotation: the template's l* joints at -x, r* at +x,
        # the head above the hips (humans) or ahead of them (quadrupeds).
        R = np.eye(3) if gt.input_rotation is None else gt.input_rotation
        pos = {k: R @ gt.all_joints[gt.all_names.index(v)] for k, v in mapped.items()}
        c = pos["hips"]
        for k, p in pos.items():
            if k[0] in "lr":
                assert np.sign(p[0] - c[0]) == (-1 if k[0] == "l" else 1), (path.stem, k)
        axis = 1 if gt.template == "human" else 2
        assert pos["head"][axis] > c[axis], path.stem
        # The artist's own joints are right with zero error.
        J = np.array([gt.all_joints[gt.all_names.index(mapped[n])] if n in mapped else np.zeros(3)
                      for n in names])
        ends = end_errors(J, names, gt, gt.template)
        assert len(ends) == 5 and max(ends.values()) == 0.0, path.stem
    # Without an explicit corpus the config's ``corpus`` key picks the folder under the shared root.
    monkeypatch.setenv("RIGJAX_SHARED", str(SHARED))
    assert load_ground_truth(MORE[0].stem).mesh_path.parent.parent.name == "rigged_more"


def test_mirror_plane_ignores_a_prop():
    """The mirror plane of a symmetric sphere set, found to the scan's step, whatever a prop on one
    side does to the weighted median."""
    rng = np.random.default_rng(3)
    half = rng.uniform([0.02, 0.1, 0.3], [0.2, 0.9, 0.6], size=(60, 3))
    r = rng.uniform(0.01, 0.05, size=60)
    x0 = 0.4873
    C = np.concatenate([half, half * [-1, 1, 1]]) + [x0, 0, 0]
    R = np.concatenate([r, r])
    prop = np.column_stack([np.full(8, x0 + 0.3), np.linspace(0.2, 0.8, 8), np.full(8, 0.45)])
    C, R = np.concatenate([C, prop]), np.concatenate([R, np.full(8, 0.06)])
    assert abs(mirror_plane_x(C, R) - x0) <= 0.2 / 80 / 2 + 1e-12


def test_midline_fat_joints_avoid_big_off_plane_spheres():
    """A head with two big 'eyes' beside the midline: the unpaired fat joints get only the fat
    spheres on the mirror plane; paired and leaf joints keep theirs; factor 0 is the original."""
    ys = np.linspace(0.1, 0.9, 17)
    spine = np.column_stack([np.full(17, 0.5), ys, np.full(17, 0.5)])
    eyes = np.array([[0.38, 0.85, 0.5], [0.62, 0.85, 0.5]])
    C = np.concatenate([spine, eyes])
    R = np.concatenate([np.full(17, 0.03), [0.08, 0.08]])
    E = np.array([(i, i + 1) for i in range(16)] + [(16, 17), (16, 18)])
    g = graph_from_edges(C, R, E)
    red = reduce_skeleton(load_skeleton("human"))
    orig = candidate_sites(g, red, dataclasses.replace(OPTS.embedding, midline_factor=0.0, fat_count=5))
    new = candidate_sites(g, red, dataclasses.replace(OPTS.embedding, midline_factor=0.5, fat_count=5))
    fat = set(np.flatnonzero(fat_vertices(g, 5)))
    for c in range(red.n_joints):
        if red.c_fat[c]:
            assert set(orig[c]) == fat and {17, 18} <= fat
            assert set(new[c]) == fat - {17, 18}
        else:
            assert np.array_equal(orig[c], new[c])
