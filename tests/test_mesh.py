"""Mesh intake: readers, repairs, diagnostics, normalization against the original, errors."""

import dataclasses
import hashlib
import json
import re
import struct
from fractions import Fraction

import numpy as np
import pytest
import trimesh
from conftest import REFERENCE, require_shared
from scipy.spatial import cKDTree

import rigjax.mesh as meshmod
from rigjax.errors import MeshError
from rigjax.mesh import Mesh, load_mesh, mesh_from_arrays, read_obj
from rigjax.params import default_options
from rigjax.procedural import make_biped, make_box, make_open_sphere, make_sphere, make_two_spheres

REFERENCE_MESHES = {
    "test": ("pinocchio_demo", "test.obj"),
    "cheb": ("pinocchio_demo", "cheb.obj"),
    **{f"Model{i}": ("cosmic_blobs", f"Model{i}.obj") for i in range(1, 9)},
}


def obj_vertices(path):
    """The ``v`` lines of an OBJ file, in file order (an independent reader)."""
    rows = [line.split()[1:4] for line in open(path) if line.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def write_obj(path, V, F):
    with open(path, "w") as f:
        f.writelines(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in V)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    return path


def signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def assert_same_point_set(A, B, tol):
    assert len(A) == len(B)
    assert cKDTree(B).query(A)[0].max() < tol and cKDTree(A).query(B)[0].max() < tol


# ------------------------------------------------------------------------------ against the original
@pytest.mark.parametrize("name", list(REFERENCE_MESHES))
def test_normalization_and_vertices_match_original(name):
    path = require_shared("corpus", *REFERENCE_MESHES[name])
    log = (require_shared("reference", "pinocchio") / f"{name}_log.txt").read_text()
    m = re.search(r"normalize: scale=(\S+) toAdd=(\S+) (\S+) (\S+)", log)
    scale, offset = float(m.group(1)), np.array([float(m.group(k)) for k in (2, 3, 4)])
    n_orig = int(re.search(r"Successfully read \S+: (\d+) vertices", log).group(1))
    mesh = load_mesh(path)
    assert mesh.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(mesh.offset, offset, atol=1e-9)
    # Same vertices in the same order as the file (and as the original after loading).
    assert mesh.n_vertices == n_orig
    np.testing.assert_array_equal(mesh.input_to_mesh, np.arange(n_orig))
    np.testing.assert_allclose(mesh.input_vertices, obj_vertices(path), rtol=0, atol=1e-12)
    attachment = REFERENCE / f"{name}_attachment.out"
    if attachment.exists():  # one line per vertex, in the original's vertex order
        assert sum(1 for _ in attachment.open()) == mesh.n_vertices
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    assert (hi - lo).max() == pytest.approx(0.9)
    np.testing.assert_allclose(0.5 * (lo + hi), 0.5, atol=1e-12)
    d = mesh.diagnostics
    assert d["watertight"] and d["components"] == 1 and d["unreferenced_vertices"] == 0
    json.dumps(d)


# ----------------------------------------------------------------------------------------- glTF scenes
@pytest.mark.parametrize(
    "model",
    ["cesium_man/CesiumMan.glb", "male_base_mesh/male_base_mesh.glb", "quaternius_wolf/Wolf.glb",
     "rigged_simple/RiggedSimple.glb", "spider/gltf_spider_animated.gltf", "fox/Fox.glb"],
)  # fmt: skip
def test_gltf_lands_in_the_frame_of_its_joints(model):
    """The merged scene equals the welded bind-pose mesh written next to it (joints' frame)."""
    path = require_shared("corpus", "rigged", model)
    bind = path.parent / (path.name.rsplit(".", 1)[0] + ".bind.obj")
    m, ref = load_mesh(path), load_mesh(bind)
    size = np.ptp(ref.input_vertices, 0).max()
    assert_same_point_set(m.input_vertices, ref.input_vertices, 1e-6 * size)
    assert m.diagnostics["components"] == ref.diagnostics["components"]
    assert m.diagnostics["welded_vertices"] > 0 and len(m.input_to_mesh) > m.n_vertices
    # Every input vertex maps onto its welded copy.
    scene = trimesh.load(path, process=False)
    raw = np.concatenate([g.vertices for g in scene.geometry.values()])
    assert len(raw) == len(m.input_to_mesh)


def test_gltf_node_transform_applied():
    """CesiumMan stores its vertices Z-up under a rotating node: without it the mesh lies on its back."""
    path = require_shared("corpus", "rigged", "cesium_man", "CesiumMan.glb")
    scene = trimesh.load(path, process=False)
    (node,) = scene.graph.nodes_geometry
    T, geom = scene.graph[node]
    assert not np.allclose(T, np.eye(4))
    raw = np.asarray(scene.geometry[geom].vertices)
    m = load_mesh(path)
    extent = np.ptp(m.input_vertices, 0)
    assert np.argmax(extent) == 1, "standing along +y once the node transform is applied"
    assert np.argmax(np.ptp(raw, 0)) != 1
    V = m.to_input_order(m.input_vertices)
    np.testing.assert_allclose(V, raw @ T[:3, :3].T + T[:3, 3], atol=1e-5)


def test_scene_built_with_trimesh(tmp_path):
    """Three boxes under translated, rotated, scaled and mirrored nodes, exported to GLB."""
    Vb, Fb = make_box((1.0, 2.0, 3.0))
    rot = trimesh.transformations.rotation_matrix(np.pi / 3, [0, 1, 1])
    transforms = [
        trimesh.transformations.translation_matrix([5.0, 0.0, 0.0]),
        trimesh.transformations.translation_matrix([0.0, -4.0, 1.0]) @ rot @ np.diag([2.0, 2.0, 2.0, 1.0]),
        np.diag([-1.0, 1.0, 1.0, 1.0]) @ trimesh.transformations.translation_matrix([3.0, 3.0, 3.0]),
    ]
    scene = trimesh.Scene()
    for i, T in enumerate(transforms):
        scene.add_geometry(trimesh.Trimesh(Vb, Fb, process=False), node_name=f"box{i}", transform=T)
    path = tmp_path / "boxes.glb"
    path.write_bytes(scene.export(file_type="glb"))
    m = load_mesh(path)
    expected = np.concatenate([Vb @ T[:3, :3].T + T[:3, 3] for T in transforms])
    assert_same_point_set(m.input_vertices, expected, 1e-5)
    d = m.diagnostics
    assert d["components"] == 3 and d["closed_components"] == 3 and d["watertight"]
    assert d["scene_geometries"] == 3 and d["overlapping_components"] == 0
    assert d["components_flipped"] == 0, "the mirrored node's faces are turned back outward on reading"
    assert signed_volume(m.vertices, m.faces) > 0
    vol = signed_volume(m.input_vertices, m.faces)
    assert vol == pytest.approx(6.0 * (1 + 8 + 1), rel=1e-6)


# --------------------------------------------------------------------------------- readers and repairs
def test_formats_agree(tmp_path):
    V, F = make_sphere(1.5, 2, center=(1.0, 2.0, 3.0))
    ref = mesh_from_arrays(V, F)
    tm = trimesh.Trimesh(V, F, process=False)
    for ext in ("obj", "off", "ply", "stl", "glb"):
        p = tmp_path / f"sphere.{ext}"
        tm.export(p)
        m = load_mesh(p)
        assert m.n_vertices == len(V), ext  # the STL triangle soup is welded back
        assert_same_point_set(m.vertices, ref.vertices, 1e-6)
        assert m.scale == pytest.approx(ref.scale, rel=1e-6) and m.diagnostics["watertight"]
    assert load_mesh(tmp_path / "sphere.stl").diagnostics["welded_vertices"] == 3 * len(F) - len(V)


def test_obj_reader(tmp_path):
    p = tmp_path / "poly.obj"
    p.write_text(
        "# a quad, a pentagon and a triangle, with texture and normal indices\n"
        "o thing\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 1.5 0 1.0\nvt 0 0\nvn 0 0 1\n"
        "f 1/1/1 2/1/1 3/1/1 4/1/1\nf 4//1 3//1 5//1\nv 2 2 2\nf -1 -4 -5\nl 1 2\n"
    )
    m = load_mesh(p)
    np.testing.assert_array_equal(
        m.faces, [[0, 1, 2], [0, 2, 3], [3, 2, 4], [5, 2, 1]]
    )  # fan (a0, a[j-1], a[j]); -1 is the last vertex read so far
    assert m.diagnostics["polygons_triangulated"] == 1
    np.testing.assert_allclose(m.input_vertices[4], [0.5, 1.5, 0.0])


def test_read_obj_keeps_the_file_order(tmp_path):
    V, F = make_sphere(subdivisions=1)
    path = write_obj(tmp_path / "s.obj", V[::-1], (len(V) - 1 - F)[:, ::-1])
    Vr, Fr, info = read_obj(path)
    np.testing.assert_array_equal(Vr, obj_vertices(path))
    np.testing.assert_array_equal(Fr, (len(V) - 1 - F)[:, ::-1])
    assert info == {"polygons_triangulated": 0, "faces_skipped": 0}
    with pytest.raises(MeshError, match="out of range"):
        read_obj(write_obj(tmp_path / "bad.obj", V[:2], F[:1]))


def test_obj_with_bom_and_crlf_reads_like_the_plain_file(tmp_path):
    ch = make_biped(seed=1)
    plain = write_obj(tmp_path / "plain.obj", ch.vertices, ch.faces)
    text = plain.read_text()  # its first line is a vertex, which a BOM would hide
    dos = tmp_path / "dos.obj"
    dos.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode("utf-8"))
    Vp, Fp, _ = read_obj(plain)
    Vd, Fd, _ = read_obj(dos)
    np.testing.assert_array_equal(Vd, Vp)
    np.testing.assert_array_equal(Fd, Fp)
    a, b = load_mesh(plain), load_mesh(dos)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)


@pytest.mark.parametrize("where", ["first", "last"])
def test_an_unreferenced_far_vertex_does_not_count(where):
    """A stray vertex at 1e6 (common in exported files) changes nothing but the index map."""
    ch = make_biped()
    stray = np.array([[1e6, 0.0, 0.0]])
    if where == "first":
        V, F = np.vstack([stray, ch.vertices]), ch.faces + 1
    else:
        V, F = np.vstack([ch.vertices, stray]), ch.faces
    clean, m = mesh_from_arrays(ch.vertices, ch.faces), mesh_from_arrays(V, F)
    np.testing.assert_array_equal(m.vertices, clean.vertices)
    np.testing.assert_array_equal(m.faces, clean.faces)
    assert m.scale == clean.scale
    np.testing.assert_array_equal(m.offset, clean.offset)
    assert m.diagnostics["welded_vertices"] == clean.diagnostics["welded_vertices"]
    assert m.diagnostics["unreferenced_vertices"] == 1
    k = 0 if where == "first" else len(V) - 1
    assert m.input_to_mesh[k] == -1
    # What the rig (and its glTF) writes as the mesh: exactly the input's referenced vertices.
    np.testing.assert_array_equal(m.input_vertices, np.delete(V, k, axis=0))
    np.testing.assert_array_equal(m.to_input_order(np.arange(m.n_vertices), fill=-1)[k], -1)


def test_a_duplicate_unreferenced_vertex_maps_onto_the_referenced_one():
    V, F = make_sphere(subdivisions=1)
    m = mesh_from_arrays(np.vstack([V[3:4], V]), F + 1)  # vertex 0 is an unused copy of vertex 4
    assert m.input_to_mesh[0] == m.input_to_mesh[4] >= 0 and m.n_vertices == len(V)


def test_large_offsets_keep_float64_precision():
    ch = make_biped()
    V = ch.vertices + np.array([1e7, -3e7, 2e7])
    m = mesh_from_arrays(V, ch.faces)
    # The normalized vertices are the exactly-rounded (V - centre) * scale + 0.5 (no cancellation).
    for i in range(0, m.n_vertices, 97):
        for c in range(3):
            exact = (Fraction(V[i, c]) - Fraction(m.centre[c])) * Fraction(m.scale) + Fraction(1, 2)
            assert abs(Fraction(m.vertices[i, c]) - exact) <= Fraction(1, 10**15)
    lo, hi = V.min(0), V.max(0)
    np.testing.assert_allclose(m.centre, 0.5 * (lo + hi), rtol=1e-15)
    assert m.scale == pytest.approx(0.9 / (hi - lo).max(), rel=1e-12)
    np.testing.assert_allclose(m.vertices, mesh_from_arrays(ch.vertices, ch.faces).vertices, atol=2e-9)
    np.testing.assert_allclose(m.to_input(m.to_normalized(V)), V, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(m.input_vertices, V)


@pytest.mark.parametrize("size", [1e-30, 1e30])
def test_extreme_sizes_normalize_the_same(size):
    V, F = make_sphere(subdivisions=2)
    ref, m = mesh_from_arrays(V, F), mesh_from_arrays(V * size + 3 * size, F)
    np.testing.assert_allclose(m.vertices, ref.vertices, atol=1e-12)
    np.testing.assert_array_equal(m.faces, ref.faces)


@pytest.mark.parametrize("size", [1e-60, 1e60, 1e200])
def test_sizes_whose_squares_overflow_are_mesh_errors(size):
    V, F = make_sphere(subdivisions=1)
    with pytest.raises(MeshError, match="units across"):
        mesh_from_arrays(V * size, F, source="huge.obj")


def test_normalize_params_change_the_result(tmp_path):
    """Each NormalizeParams field reaches mesh_from_arrays, and load_mesh passes the object on."""
    base = default_options().normalize
    V, F = make_box(extents=(2.0, 1.0, 0.5))
    m = mesh_from_arrays(V, F)
    small = dataclasses.replace(base, longest_side=0.45)
    half = mesh_from_arrays(V, F, params=small)
    assert np.ptp(m.vertices, axis=0).max() == pytest.approx(base.longest_side)
    assert np.ptp(half.vertices, axis=0).max() == pytest.approx(0.45)
    loaded = load_mesh(write_obj(tmp_path / "box.obj", V, F), params=small)
    np.testing.assert_allclose(loaded.vertices, half.vertices)
    # Two copies of the box 1e-6 apart: welded only with a tolerance above 1e-6 / diagonal.
    V2, F2 = np.concatenate([V, V + 1e-6]), np.concatenate([F, F + len(V)])
    apart = mesh_from_arrays(V2, F2)
    welded = mesh_from_arrays(V2, F2, params=dataclasses.replace(base, weld_tolerance=1e-4))
    assert apart.diagnostics["welded_vertices"] == 0 and apart.n_vertices == 16
    assert welded.diagnostics["welded_vertices"] == 8 and welded.n_vertices == 8
    # The overlap diagnostic is skipped above the face limit.
    Vt, Ft = make_two_spheres(distance=1.3)
    assert mesh_from_arrays(Vt, Ft).diagnostics["overlapping_components"] == 2
    skip = dataclasses.replace(base, overlap_check_max_faces=10)
    assert mesh_from_arrays(Vt, Ft, params=skip).diagnostics["overlapping_components"] is None


def test_weld_clean_and_index_map():
    # Two triangles of a unit square with split vertices, a collapsed face, a zero-area face,
    # a repeated face, and a vertex no face uses.
    V = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [9, 9, 9], [0, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0]], float
    )
    F = np.array([[0, 1, 2], [4, 5, 6], [0, 4, 1], [0, 7, 2], [1, 2, 0], [6, 4, 5]])
    m = mesh_from_arrays(V, F)
    d = m.diagnostics
    assert d["welded_vertices"] == 2
    assert d["collapsed_faces_removed"] == 1 and d["zero_area_faces_removed"] == 1
    assert d["duplicate_faces_removed"] == 2 and d["opposite_face_pairs_removed"] == 0
    assert d["unreferenced_vertices"] == 2  # (9, 9, 9) and the centre point only used by a removed face
    np.testing.assert_array_equal(m.input_to_mesh, [0, 1, 2, -1, 0, 2, 3, -1])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(m.to_input_order(m.input_vertices)[[0, 1, 2, 4, 5, 6]], V[[0, 1, 2, 4, 5, 6]])
    assert np.isnan(m.to_input_order(np.ones(4))[3])
    # "nearest": (9, 9, 9) takes vertex 2 = (1, 1, 0)'s value, the centre point one of its corners.
    near = m.to_input_order(np.arange(4.0), fill="nearest")
    assert near[3] == 2.0 and near[7] in (0.0, 1.0, 2.0, 3.0)
    np.testing.assert_array_equal(near[[0, 1, 2, 4, 5, 6]], [0, 1, 2, 0, 2, 3])
    assert d["boundary_edges"] == 4 and not d["watertight"]
    json.dumps(d)


def test_opposite_pair_is_a_membrane():
    """Two unit cubes sharing a face: the doubled inner wall goes, one closed box remains."""
    Va, Fa = make_box(center=(0.5, 0.5, 0.5))
    Vb, Fb = Va * [-1.0, 1.0, 1.0] + [2.0, 0.0, 0.0], Fa[:, ::-1]  # A mirrored about x = 1
    m = mesh_from_arrays(np.concatenate([Va, Vb]), np.concatenate([Fa, Fb + 8]))
    d = m.diagnostics
    assert d["welded_vertices"] == 4 and d["opposite_face_pairs_removed"] == 2
    assert d["watertight"] and d["components"] == 1
    assert signed_volume(m.input_vertices, m.faces) == pytest.approx(2.0)


def test_orientation_repairs():
    V, F = make_sphere(1.0, 2)
    inside_out = mesh_from_arrays(V, F[:, ::-1])
    assert inside_out.diagnostics["components_flipped"] == 1
    assert signed_volume(inside_out.vertices - 0.5, inside_out.faces) > 0
    G = F.copy()
    G[[3, 10]] = G[[3, 10]][:, ::-1]
    m = mesh_from_arrays(V, G)
    assert m.diagnostics["inconsistent_edges"] == 6 and m.diagnostics["faces_reoriented"] == 2
    np.testing.assert_array_equal(np.sort(m.faces, 1), np.sort(F, 1))
    assert signed_volume(m.vertices - 0.5, m.faces) > 0
    fine = mesh_from_arrays(V, F)
    assert fine.diagnostics["faces_reoriented"] == 0 and fine.diagnostics["components_flipped"] == 0


def test_open_several_and_overlapping_are_accepted():
    V, F = make_open_sphere()
    d = mesh_from_arrays(V, F).diagnostics
    assert d["boundary_edges"] > 0 and not d["watertight"] and d["closed_components"] == 0
    d = mesh_from_arrays(*make_two_spheres(1.0, 3.0)).diagnostics
    assert d["components"] == 2 and d["closed_components"] == 2 and d["overlapping_components"] == 0
    d = mesh_from_arrays(*make_two_spheres(1.0, 1.1)).diagnostics
    assert d["components"] == 2 and d["overlapping_components"] == 2
    Va, Fa = make_sphere(1.0, 2)
    Vb, Fb = make_sphere(0.3, 1)  # wholly inside the big one
    d = mesh_from_arrays(np.concatenate([Va, Vb]), np.concatenate([Fa, Fb + len(Va)])).diagnostics
    assert d["overlapping_components"] == 1 and d["component_faces"] == [len(Fa), len(Fb)]
    # A non-manifold edge: three triangles sharing one edge.
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    d = mesh_from_arrays(V, [[0, 1, 2], [1, 0, 3], [0, 1, 4]]).diagnostics
    assert d["non_manifold_edges"] == 1 and d["components"] == 1


def test_normalization_brute_force():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(50, 3)) * [3.0, 1.0, 0.5] + [10.0, -4.0, 2.0]
    F = np.array([[i, (i + 1) % 50, (i + 7) % 50] for i in range(50)])
    m = mesh_from_arrays(V, F)
    used = np.unique(F)
    lo, hi = V[used].min(0), V[used].max(0)
    assert m.scale == pytest.approx(0.9 / (hi - lo).max())
    np.testing.assert_allclose(m.offset, 0.5 - 0.5 * (lo + hi) * m.scale)
    np.testing.assert_allclose(m.to_input(m.to_normalized(V)), V)
    assert isinstance(m, Mesh) and m.source == "<arrays>"
    t = m.to_trimesh()
    np.testing.assert_array_equal(t.vertices, m.vertices)
    np.testing.assert_array_equal(t.faces, m.faces)
    np.testing.assert_allclose(m.to_trimesh(input_coordinates=True).vertices, m.input_vertices)


def test_file_is_never_modified(tmp_path):
    V, F = make_sphere(1.0, 1)
    paths = [write_obj(tmp_path / "s.obj", V, F[:, ::-1])]  # inside out: repaired in memory only
    trimesh.Trimesh(V, F, process=False).export(tmp_path / "s.glb")
    paths.append(tmp_path / "s.glb")
    for p in paths:
        before = (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        load_mesh(p)
        assert (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) == before
    Vc, Fc = V.copy(), F.copy()
    mesh_from_arrays(Vc, Fc[:, ::-1])
    np.testing.assert_array_equal(Vc, V)


# -------------------------------------------------------------------------------------------- errors
def _bad_files(tmp):
    V, F = make_sphere(1.0, 1)
    tm = trimesh.Trimesh(V, F, process=False)
    (tmp / "dir.obj").mkdir()
    (tmp / "garbage.obj").write_bytes(b"\x00\x01\x02 this is not a mesh \xff\xfe\n" * 20)
    (tmp / "empty.obj").write_text("")
    (tmp / "comments.obj").write_text("# nothing\n\n")
    (tmp / "nan.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    (tmp / "same.obj").write_text("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\nf 3 2 1\n")
    (tmp / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp / "range.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n")
    (tmp / "letters.obj").write_text("v 0 zero 0\n")
    (tmp / "mesh.xyz").write_text("0 0 0\n")
    (tmp / "noext").write_text("v 0 0 0\n")
    full = tm.export(file_type="ply")
    (tmp / "truncated.ply").write_bytes(full[: len(full) // 2])
    ascii_ply = tm.export(file_type="ply", encoding="ascii")
    (tmp / "truncated_ascii.ply").write_bytes(ascii_ply[: len(ascii_ply) // 2])
    glb = tm.export(file_type="glb")
    (tmp / "truncated.glb").write_bytes(glb[: len(glb) // 2])
    return {
        "missing.obj": "no such file",
        "dir.obj": "directory",
        "mesh.xyz": "unsupported format",
        "noext": "unsupported format",
        "garbage.obj": "no vertices",
        "empty.obj": "empty file",
        "comments.obj": "no vertices",
        "nan.obj": "not finite",
        "same.obj": "zero extent",
        "points.obj": "no triangles",
        "range.obj": "out of range",
        "letters.obj": "bad vertex",
        "truncated.ply": "cannot read PLY",
        "truncated_ascii.ply": "cannot read PLY",
        "truncated.glb": "cannot read GLB",
    }


def test_errors_name_the_file_and_the_problem(tmp_path):
    for name, problem in _bad_files(tmp_path).items():
        path = tmp_path / name
        with pytest.raises(MeshError) as e:
            load_mesh(path)
        msg = str(e.value)
        assert "\n" not in msg, msg
        assert msg.startswith(str(path)), msg
        assert problem in msg, (name, msg)


def test_array_errors():
    V, F = make_box()
    for bad_V, bad_F, problem in [
        (np.zeros((0, 3)), F, "no vertices"),
        (V[:, :2], F, r"\(n, 3\) array"),
        (V, F[:, :2], r"\(m, 3\) array"),
        (V, np.zeros((0, 3), int), "no triangles"),
        (V, F + 8, "out of range"),
        (V, F - 1, "out of range"),
        (V, F + 0.5, "integers"),
        (np.where(np.arange(8)[:, None] == 3, np.inf, V), F, "not finite"),
        (np.ones((8, 3)), F, "zero extent"),
        (V, [[0, 1, 2], [2, 1, 0]], "no triangle left"),
    ]:
        with pytest.raises(MeshError, match=problem):
            mesh_from_arrays(bad_V, bad_F, source="thing")


def _write_skinned_glb(path, V, F, nodes, ibm):
    """A minimal GLB: meshes 0 (skinned, skin 0) and 1 share one box; ``ibm`` (J, 4, 4)."""
    blobs = [
        V.astype("<f4").tobytes(),
        F.astype("<u4").tobytes(),
        ibm.transpose(0, 2, 1).astype("<f4").tobytes(),
    ]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}] * 2,
        "skins": [{"joints": [1, 2], "inverseBindMatrices": 2}],
        "buffers": [{"byteLength": int(offsets[-1])}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": int(offsets[i]), "byteLength": len(b)} for i, b in enumerate(blobs)
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(V), "type": "VEC3",
             "min": V.min(0).tolist(), "max": V.max(0).tolist()},
            {"bufferView": 1, "componentType": 5125, "count": F.size, "type": "SCALAR"},
            {"bufferView": 2, "componentType": 5126, "count": len(ibm), "type": "MAT4"},
        ],
    }  # fmt: skip
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    bin_ = b"".join(blobs)
    bin_ += b"\0" * (-len(bin_) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(bin_), 0x004E4942) + bin_
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def test_skinned_gltf_is_placed_in_bind_pose(tmp_path):
    """A skinned mesh ignores its node transform; a rigid part rides its joint into the bind pose."""
    V, F = make_box((1.0, 1.0, 1.0))
    K = np.diag([2.0, 2.0, 2.0, 1.0])
    K[:3, 3] = [0.0, 0.0, 5.0]  # bind space -> world
    T = trimesh.transformations.translation_matrix
    W0 = T([1.0, 0.0, 0.0])  # joint 0: rest pose == bind pose
    W1_rest = W0 @ T([0.0, 2.0, 0.0]) @ trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    W1_bind = T([1.0, 2.0, 0.0])  # joint 1 was bound unrotated
    ibm = np.array([np.linalg.inv(W0) @ K, np.linalg.inv(W1_bind) @ K])
    nodes = [
        {"name": "root", "children": [1, 3]},
        {"name": "j0", "translation": [1.0, 0.0, 0.0], "children": [2]},
        {
            "name": "j1",
            "translation": [0.0, 2.0, 0.0],
            "rotation": [0.0, 0.0, 2**-0.5, 2**-0.5],
            "children": [4],
        },
        {"name": "skinned", "mesh": 0, "skin": 0, "translation": [100.0, 100.0, 100.0]},
        {"name": "rigid", "mesh": 1, "translation": [0.0, 0.5, 0.0]},
    ]
    path = _write_skinned_glb(tmp_path / "skinned.glb", V, F, nodes, ibm)
    m = load_mesh(path)
    expected = np.concatenate([V * 2.0 + [0.0, 0.0, 5.0], V + [1.0, 2.5, 0.0]])
    assert_same_point_set(m.input_vertices, expected, 1e-6)
    assert m.diagnostics["geometries_placed_by_skin"] == 2 and m.diagnostics["components"] == 2
    # trimesh alone (node transforms: the rest pose, the skinned node's own transform) differs.
    plain = trimesh.load(path, process=False).to_geometry()
    rigid_rest = (V + [0.0, 0.5, 0.0]) @ W1_rest[:3, :3].T + W1_rest[:3, 3]
    assert cKDTree(plain.vertices).query(rigid_rest)[0].max() < 1e-6
    assert cKDTree(expected).query(plain.vertices)[0].max() > 1.0


def test_plain_obj_fast_path_reads_like_the_general_parser(tmp_path, monkeypatch):
    """The vectorised reader of plain OBJ files gives the general parser's arrays and look, and
    leaves anything else (vt, quads, negative indices, a vertex after a face, bad numbers) to it."""
    ch = make_biped(seed=2)
    plain = write_obj(tmp_path / "plain.obj", ch.vertices, ch.faces)
    body = plain.read_text()
    cases = {
        "plain": body,
        "comments": "# c\no x\ng y\ns off\n\n" + body,
        "vt": body + "vt 0 0\n",
        "quad": body + "f 1 2 3 4\n",
        "negative": body + "f -1 -2 -3\n",
        "vertex after a face": body + "v 0 0 0\nf 1 2 3\n",
        "tabs": body.replace("v ", "v\t", 1),
        "four coordinates": body.replace("\nv ", "\nv 1 ", 1),
    }
    for name, text in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.obj"
        p.write_text(text)
        fast = meshmod._parse_obj(p, True)
        assert (meshmod._parse_plain_obj(text, True) is not None) == (name in ("plain", "comments")), name
        with monkeypatch.context() as mp:
            mp.setattr(meshmod, "_parse_plain_obj", lambda text, corners: None)
            slow = meshmod._parse_obj(p, True)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
        assert fast[2] == slow[2]
        for k in ("vt", "vn", "corner", "material"):
            assert fast[3][k].shape == slow[3][k].shape and fast[3][k].dtype == slow[3][k].dtype
            np.testing.assert_array_equal(fast[3][k], slow[3][k])
        assert fast[3]["mtl_names"] == slow[3]["mtl_names"] and fast[3]["mtllib"] == slow[3]["mtllib"]
    bad = tmp_path / "bad.obj"
    bad.write_text(body + "f 1 2 x\n")
    with pytest.raises(MeshError, match="bad face"):
        load_mesh(bad)
