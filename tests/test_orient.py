"""Orientation search on procedural characters rotated by known frames; rotation parsing."""

import numpy as np
import pytest
from conftest import SHARED, require_shared
from test_search import JumpingClock

from rigjax import search
from rigjax.errors import EmbeddingError
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.orient import (
    angle_between,
    axis_rotations,
    frame_rotation,
    mirror_angle,
    mirror_plane,
    orient,
    parse_rotation,
    rotate_points,
    rotated_graph,
    screen,
    snap_to_axis,
    yaw,
)
from rigjax.params import default_options
from rigjax.procedural import make_biped, make_quadruped
from rigjax.search import discrete_embed
from rigjax.skeleton import load_skeleton, reduce_skeleton
from rigjax.spheres import discretize


def test_axis_rotations_are_the_24_proper_ones():
    Rs = axis_rotations()
    assert Rs.shape == (24, 3, 3)
    assert np.allclose(Rs[0], np.eye(3))
    assert all(np.isclose(np.linalg.det(R), 1.0) for R in Rs)
    assert len({R.round().astype(int).tobytes() for R in Rs}) == 24


def test_parse_rotation_composes_in_order():
    a, b = parse_rotation("x,90"), parse_rotation("0,1,0,90")
    assert np.allclose(a @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(parse_rotation(["x,90", "0,1,0,90"]), b @ a)
    assert np.allclose(parse_rotation([]), np.eye(3))
    assert np.allclose(parse_rotation(["0,1,1,180"]) @ [0, 1, 0], [0, 0, 1])
    with pytest.raises(ValueError):
        parse_rotation("x")


def test_frame_rotation_maps_up_and_forward():
    R = frame_rotation(up="+z", forward="+x")
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0]) and np.allclose(R @ [1, 0, 0], [0, 0, 1])
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(frame_rotation("+y", "+x"), [[0, 0, -1], [0, 1, 0], [1, 0, 0]])  # male_base_mesh
    with pytest.raises(ValueError):
        frame_rotation("+y", "-y")


@pytest.fixture(scope="module")
def biped():
    m = make_biped().to_mesh()
    return m, discretize(m)


@pytest.fixture(scope="module")
def quadruped():
    m = make_quadruped().to_mesh()
    return m, discretize(m)


def _recover(mesh, disc, template, Rin):
    # The input is the canonical character turned by Rin^-1: the answer is Rin.
    g = rotated_graph(disc.graph, Rin.T)
    V = rotate_points(mesh.vertices, Rin.T)
    r = orient(g, reduce_skeleton(load_skeleton(template)), V)
    return r, angle_between(r.R, Rin)


@pytest.mark.parametrize("k, deg", [(0, 0.0), (5, 15.0), (13, -20.0), (22, 180.0)])
def test_orient_recovers_biped(biped, k, deg):
    Rin = yaw(deg) @ axis_rotations()[k]
    r, err = _recover(*biped, "human", Rin)
    assert err < 15.0, (err, r.votes)
    assert r.front_score > 0.5


@pytest.mark.parametrize("k, deg", [(3, 10.0), (17, 180.0)])
def test_orient_recovers_quadruped(quadruped, k, deg):
    Rin = yaw(deg) @ axis_rotations()[k]
    r, err = _recover(*quadruped, "quadruped", Rin)
    assert err < 15.0, (err, r.votes)


def test_snap_to_axis_is_the_least_rotation_onto_the_nearest_axis():
    d = yaw(15.0) @ np.array([1.0, 0.0, 0.0])
    S, deg = snap_to_axis(d)
    assert np.isclose(deg, 15.0) and np.allclose(S @ d, [1.0, 0.0, 0.0])
    assert np.allclose(S, yaw(-15.0))  # about the axis across both (here the up axis)
    S, deg = snap_to_axis([0.0, -2.0, 0.0])
    assert deg == 0.0 and np.allclose(S, np.eye(3))


def test_same_rotation_holds_across_rounding():
    # A snapped frame's 180-degree partner is found as yaw(180) @ (Q @ S) and as (yaw(180) @ Q) @ S;
    # the two differ by rounding, where the angle between them is ill-conditioned (arccos near 1).
    from rigjax.orient import same_rotation

    S, _ = snap_to_axis([0.93, 0.02, -0.37])
    for Q in axis_rotations():
        assert same_rotation(yaw(180.0) @ (Q @ S), (yaw(180.0) @ Q) @ S)
        assert not same_rotation(Q @ S, yaw(180.0) @ Q @ S)


@pytest.mark.parametrize("k, deg", [(0, 0.0), (5, 15.0), (13, -20.0)])
def test_mirror_plane_of_a_turned_character(biped, quadruped, k, deg):
    # The procedural characters are left/right symmetric about x = 0.5: turned by R, the plane's
    # normal is R @ e_x; the residual is that of a symmetric mesh.
    R = axis_rotations()[k] @ yaw(deg)
    for m, _ in (biped, quadruped):
        mp = mirror_plane(rotate_points(m.vertices, R), m.faces)
        assert np.degrees(np.arccos(min(1.0, abs(mp.normal @ R[:, 0])))) < 1.0
        assert mp.residual < default_options().orient.mirror_max_residual
        assert np.isclose(abs(mp.offset - mp.normal @ rotate_points([[0.5, 0.5, 0.5]], R)[0]), 0.0,
                          atol=0.01)


def test_a_lopsided_mesh_has_a_large_mirror_residual(biped):
    # The biped with one arm's vertices pulled far out: no plane maps it onto itself.
    m, _ = biped
    V = np.asarray(m.vertices).copy()
    arm = (V[:, 0] > 0.65) & (V[:, 1] > 0.6)
    V[arm] += [0.0, 0.0, 0.3]
    assert mirror_plane(V, m.faces).residual > default_options().orient.mirror_max_residual


@pytest.mark.parametrize("k, deg", [(5, 15.0), (13, -17.0)])
def test_orient_with_the_mirror_snaps_the_turn(biped, k, deg):
    m, disc = biped
    Rin = yaw(deg) @ axis_rotations()[k]
    g = rotated_graph(disc.graph, Rin.T)
    V = rotate_points(m.vertices, Rin.T)
    mp = mirror_plane(V, m.faces)
    r = orient(g, reduce_skeleton(load_skeleton("human")), V, mirror=mp)
    assert angle_between(r.R, Rin) < 1.0, angle_between(r.R, Rin)
    assert abs(r.snap_degrees - abs(deg)) < 1.0 and not r.yaws_tried
    # Only the 8 frames with the template's x axis on the mirror normal were searched.
    assert len(r.candidates) <= 8 and all(mirror_angle(R, mp.normal) < 1.0 for R, _ in r.candidates)
    assert mirror_angle(r.axis_runner_up, mp.normal) < 1.0
    # ... and the axis runner-up has other axes: neither the frame nor its 180-degree partner.
    assert min(angle_between(r.axis_runner_up, F) for F in (r.R, r.runner_up)) > 45.0


def test_orient_searches_every_frame_when_no_frame_across_the_mirror_fits(biped, monkeypatch):
    import rigjax.orient as O

    m, disc = biped
    mp = mirror_plane(m.vertices, m.faces)
    real = O._run_screen

    def no_fit_across(f, *a, **k):  # every frame across the mirror plane "dies" with nothing found
        if mirror_angle(f.R, mp.normal) < 30.0:
            f.screened, f.dead, f.rescued, f.problem = True, None, True, None
            return f
        return real(f, *a, **k)

    monkeypatch.setattr(O, "_run_screen", no_fit_across)
    r = orient(disc.graph, reduce_skeleton(load_skeleton("human")), m.vertices, mirror=mp)
    assert np.isfinite(r.penalty) and mirror_angle(r.R, mp.normal) > 30.0
    assert len(r.candidates) > 8


def test_a_wrong_mirror_plane_is_overruled(biped):
    # A flat figure can be more symmetric front to back than left to right (the demo test.obj):
    # given the biped's front/back plane as its mirror, the frames across it fit far worse than
    # the upright one, which overrules the plane (in orient and in the verdict's frame check).
    from rigjax.orient import MirrorPlane, frame_check

    m, disc = biped
    red = reduce_skeleton(load_skeleton("human"))
    wrong = MirrorPlane(normal=np.array([0.0, 0.0, 1.0]), offset=0.5, residual=0.001)
    right = orient(disc.graph, red, m.vertices, mirror=mirror_plane(m.vertices, m.faces))
    r = orient(disc.graph, red, m.vertices, mirror=wrong)
    assert right.mirror_used and not r.mirror_used and r.yaws_tried
    assert angle_between(r.R, np.eye(3)) < 1e-6 and np.isclose(r.penalty, right.penalty)
    assert any(mirror_angle(R, wrong.normal) < 1.0 for R, _ in r.candidates)  # it was tried first
    assert frame_check(disc.graph, red, m.vertices, mirror=wrong)["mirror_angle"] is None


def test_frame_check_with_the_mirror(biped):
    from rigjax.orient import frame_check

    m, d = biped
    red = reduce_skeleton(load_skeleton("human"))
    mp = mirror_plane(m.vertices, m.faces)
    ok = frame_check(d.graph, red, m.vertices, mirror=mp)
    assert ok["mirror_angle"] < 1.0 and mirror_angle(ok["best_other_R"], mp.normal) < 1.0
    assert ok["axis_gap"] >= frame_check(d.graph, red, m.vertices)["axis_gap"]  # fewer rivals
    T = yaw(90.0)  # facing sideways: the template's x axis is the mesh's front
    V = rotate_points(m.vertices, T)
    side = frame_check(rotated_graph(d.graph, T), red, V, mirror=mirror_plane(V, m.faces))
    assert side["mirror_angle"] > 85.0


def test_frame_check_of_a_right_and_a_flipped_frame(biped):
    from rigjax.orient import frame_check

    m, d = biped
    red = reduce_skeleton(load_skeleton("human"))
    ok = frame_check(d.graph, red, m.vertices)
    assert ok["front_score"] > 0.5 and ok["axis_gap"] > 0.07
    F = yaw(180)
    bad = frame_check(rotated_graph(d.graph, F), red, rotate_points(m.vertices, F))
    assert bad["front_score"] < -0.5


def test_a_dead_screening_beam_is_rescued(monkeypatch):
    """On a many-part dev character (quaternius_woman_2017, upright) every state of the width-16
    screening beam is a dead end; the rescue (small exact search, then a wider beam) finds the
    embedding the full exact search finds."""
    require_shared("corpus", "rigged_more")
    opts = default_options()
    m = load_mesh(SHARED / "corpus" / "rigged_more" / "quaternius_woman_2017" / "Animated_Woman.bind.obj")
    R = frame_rotation(up="+y", forward="+x")  # its correspondence: y up, facing +x
    graph = discretize(mesh_from_arrays(m.input_vertices @ R.T, m.faces)).graph
    red = reduce_skeleton(load_skeleton("human"))
    with pytest.raises(EmbeddingError):
        discrete_embed(graph, red, beam_width=opts.orient.beam_width, fallback=False)
    got = screen(graph, red)
    assert got is not None
    # The rescue's budget is expansions: a clock running a day per reading changes nothing.
    monkeypatch.setattr(search, "time", JumpingClock())
    again = screen(graph, red)
    assert again is not None and np.array_equal(again.sites, got.sites) and again.penalty == got.penalty
    assert again.report["stopped_by"] == got.report["stopped_by"] != "time"
    monkeypatch.undo()
    best = discrete_embed(graph, red)
    assert best.report["optimal"] is True
    assert got.penalty == pytest.approx(best.penalty, rel=1e-9)


def _screen_every_frame(frames, reduced, weights, params, embed_params, needed):
    from rigjax import orient as O

    for f in frames:  # no bound consulted: the search of every frame, as before the pruning
        O._run_screen(f, reduced, weights, params, embed_params)


@pytest.mark.parametrize("k, deg", [(0, 0.0), (13, -20.0)])
def test_frames_left_unscreened_by_their_bound_change_nothing(biped, monkeypatch, k, deg):
    """orient and frame_check skip frames whose search's lower bound cannot beat the frames they
    would have to: the outcome equals screening all of them, and frames were in fact skipped."""
    from rigjax import orient as O

    m, d = biped
    Rin = yaw(deg) @ axis_rotations()[k]
    g, V = rotated_graph(d.graph, Rin.T), rotate_points(m.vertices, Rin.T)
    red = reduce_skeleton(load_skeleton("human"))
    pruned, check = orient(g, red, V), O.frame_check(g, red, V)
    with monkeypatch.context() as mp:
        mp.setattr(O, "_screen_until", _screen_every_frame)
        full, check_full = orient(g, red, V), O.frame_check(g, red, V)
    assert len(pruned.candidates) < len(full.candidates)  # frames were skipped
    assert np.allclose(pruned.R, full.R) and np.allclose(pruned.runner_up, full.runner_up)
    for a in ("penalty", "runner_up_penalty", "front_score", "axis_runner_up_penalty"):
        assert getattr(pruned, a) == getattr(full, a), a
    np.testing.assert_array_equal(pruned.embedding.sites, full.embedding.sites)
    for a in ("front_score", "axis_gap", "flip_penalty", "best_other_penalty"):
        assert check[a] == check_full[a], a
    # the frames that were screened scored what they score when every frame is
    screened = {np.round(R, 9).tobytes(): p for R, p in full.candidates}
    for R, p in pruned.candidates:
        assert screened[np.round(R, 9).tobytes()] == p


def test_the_search_bound_is_below_every_frames_penalty(biped):
    m, d = biped
    red = reduce_skeleton(load_skeleton("human"))
    for R in axis_rotations()[:6]:
        g = rotated_graph(d.graph, R)
        pb = search.prepare_search(g, red, beam_width=16)
        try:
            beam = discrete_embed(g, red, beam_width=16, fallback=False, problem=pb).penalty
        except EmbeddingError:
            beam = np.inf
        exact = discrete_embed(g, red, beam_width=0).penalty if np.isfinite(beam) else np.inf
        assert pb.lower_bound <= exact + 1e-12 <= beam + 2e-12


def test_a_beat_prunes_frames_and_keeps_everything_below_it(biped):
    """orient(beat=b) searches only for penalties below b: a template that fits well is found
    exactly as without it; one that cannot get below b is pruned (fewer frames, an error or a
    penalty of at least b), never reported below b unless it is."""
    m, d = biped
    human = reduce_skeleton(load_skeleton("human"))
    quad = reduce_skeleton(load_skeleton("quadruped"))
    full = orient(d.graph, human, m.vertices)
    beat = full.penalty + 0.12
    kept = orient(d.graph, human, m.vertices, beat=beat)
    assert np.allclose(kept.R, full.R) and kept.penalty == full.penalty and kept.beat == beat
    assert kept.front_score == full.front_score
    np.testing.assert_array_equal(kept.embedding.sites, full.embedding.sites)
    if full.axis_runner_up_penalty < beat:
        assert kept.axis_runner_up_penalty == full.axis_runner_up_penalty
    else:
        assert kept.axis_runner_up_penalty >= beat
    q_full = orient(d.graph, quad, m.vertices)
    assert q_full.penalty >= beat  # a quadruped fits a biped much worse: the case being pruned
    try:
        q = orient(d.graph, quad, m.vertices, beat=beat)
    except EmbeddingError as e:
        assert "below" in str(e)
    else:
        assert q.penalty >= beat
        assert len(q.candidates) < len(q_full.candidates)
