"""Bad, awkward and hostile inputs to the ``rigjax`` command line: does every one get a clear answer?

Each case runs ``python -m rigjax.cli ...`` in a fresh process on files this script writes into a
temporary folder, and checks the promise of issue 16:

- exit 0 with a complete result (``rig``: skeleton.out, attachment.out, rig.glb and a readable
  report.json in ``--out``; ``animate``: a non-empty output file), or
- exit 1 with exactly one stderr line (progress lines ``[rigjax] ...`` aside) and nothing written
  or changed at ``--out``; argparse's own usage errors (exit 2 with ``usage:``) count as this;
- never an internal error (exit 2), a traceback, a crash, a kill or a hang (timeout, memory guard);
- the input files' bytes unchanged; no ``.rigjax-tmp-*`` left beside ``--out`` or in the cwd.

A case also says what a user would want (a rig, an error, or either); a valid input refused or
a bad one accepted is counted as a surprise (not a broken promise). For inputs that are the clean
biped in disguise (offset, BOM, quads, flipped faces, ...) the joints are compared with the clean
biped's rig (``dj``: largest joint distance / height).

    python benchmarks/bench_bad_inputs.py [--quick] [--only SUBSTR ...] [--save TABLE.txt]

Exits 1 if any case breaks the promise. Peak memory is the child's ``ru_maxrss`` (``os.wait4``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from rigjax.io.pinocchio import read_skeleton_out, write_skeleton_out
from rigjax.procedural import make_biped, make_quadruped
from rigjax.skeleton import load_skeleton

RIG_FILES = ("skeleton.out", "attachment.out", "rig.glb", "report.json")
MOTION = Path(__file__).resolve().parent.parent.parent / "shared" / "corpus" / "motion" / "walk.txt"
HEIGHT = 1.7  # the seed-0 biped's height (input units), for the joint deviation


@dataclass
class Case:
    """One command line run. ``args`` follow ``rigjax``; ``inputs`` are hashed before and after;
    ``out`` is the --out path checked for completeness / untouchedness; ``kind`` "rig", "animate"
    or "other"; ``want`` "ok", "error" or "any"; ``same`` (scale, offset) maps the clean biped's
    joints to this case's frame, for the joint comparison; ``na`` a reason the case cannot be
    tested here."""

    name: str
    args: list[str]
    inputs: list[Path] = field(default_factory=list)
    out: Path | None = None
    kind: str = "rig"
    want: str = "error"
    quick: bool = False
    same: tuple[float, float] | None = None
    na: str | None = None
    timeout: float = 180.0


@dataclass
class Result:
    case: Case
    rc: int | None
    seconds: float
    mib: float
    first: str
    verdict: str
    broken: str | None
    note: str = ""


# ----------------------------------------------------------------------------------------- files


def write_obj(path: Path, V, F, *, newline: str = "\n", bom: bool = False, head: str = "",
              face_fmt: Callable[[np.ndarray], str] | None = None) -> Path:
    """An OBJ with full-precision coordinates; faces 1-based unless ``face_fmt`` formats a row."""
    lines = [head] if head else []
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(V, dtype=np.float64).tolist()]
    if face_fmt is None:
        lines += ["f " + " ".join(str(int(i) + 1) for i in f) for f in F]
    else:
        lines += [face_fmt(np.asarray(f)) for f in F]
    text = newline.join(lines) + newline
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode("utf-8"))
    return path


def polygons(F: np.ndarray) -> list[list[int]]:
    """Merge triangle pairs (and some triples) sharing an edge into quads and pentagons whose fan
    from the first vertex gives back the original triangles; the rest stay triangles."""
    owner = {}
    for k, (a, b, c) in enumerate(F.tolist()):
        owner[(a, b)] = owner[(b, c)] = owner[(c, a)] = k
    used = np.zeros(len(F), bool)
    out = []
    for k, (a, b, c) in enumerate(F.tolist()):
        if used[k]:
            continue
        used[k] = True
        j = owner.get((c, b))  # the neighbour across edge b-c: (c, b, d)
        if j is None or used[j] or k % 3 == 2:
            out.append([a, b, c])
            continue
        used[j] = True
        tri = F[j].tolist()
        d = tri[(tri.index(b) + 1) % 3]
        poly = [b, d, c, a]  # fan from b: (b, d, c), (b, c, a)
        e_face = owner.get((b, a))  # (b, a, e) continues the fan
        if k % 3 == 1 and e_face is not None and not used[e_face]:
            tri = F[e_face].tolist()
            poly.append(tri[(tri.index(a) + 1) % 3])
            used[e_face] = True
        out.append(poly)
    return out


def tree_hash(p: Path) -> str | None:
    """sha256 of a file, of a folder's (relative path, bytes) pairs, or None if absent."""
    if p.is_symlink() and not p.exists():
        return "dangling:" + os.readlink(p)
    if not p.exists():
        return None
    h = hashlib.sha256()
    if p.is_file():
        h.update(p.read_bytes())
    elif p.is_dir():
        for q in sorted(p.rglob("*")):
            h.update(str(q.relative_to(p)).encode())
            if q.is_file():
                h.update(q.read_bytes())
    return h.hexdigest()


def toml_cfg(d: Path, name: str, text: str | bytes) -> Path:
    p = d / name
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    return p


def build_cases(tmp: Path) -> list[Case]:
    """Write every input under ``tmp`` and return the cases (the clean biped rig first)."""
    inp = tmp / "in"
    outs = tmp / "out"
    inp.mkdir()
    outs.mkdir()
    ch = make_biped(seed=0)
    V, F = ch.vertices, ch.faces
    rng = np.random.default_rng(0)
    clean = write_obj(inp / "biped.obj", V, F)
    clean_rig = outs / "clean"
    cases: list[Case] = []

    def o(name: str) -> Path:
        return outs / name

    def rig(name, mesh, *extra, want="error", quick=False, same=None, inputs=(), out=None, **kw):
        out = o(name.replace(" ", "_").replace("/", "_")) if out is None else out
        cases.append(Case(name, ["rig", str(mesh), "--out", str(out), "-q", *extra],
                          [Path(mesh), *inputs], out, "rig", want, quick, same, **kw))

    # -- meshes
    rig("clean biped", clean, want="ok", quick=True, same=(1.0, 0.0), out=clean_rig)
    rig("missing file", inp / "nope.obj", quick=True)
    (inp / "folder.obj").mkdir()
    rig("folder as mesh", inp / "folder.obj")
    (inp / "dangling.obj").symlink_to(inp / "gone.obj")
    rig("dangling symlink", inp / "dangling.obj")
    (inp / "empty.obj").write_bytes(b"")
    rig("empty file", inp / "empty.obj")
    (inp / "garbage.obj").write_bytes(rng.integers(0, 256, 20000, dtype=np.uint8).tobytes())
    rig("binary garbage .obj", inp / "garbage.obj", quick=True)
    shutil.copy(clean, inp / "biped.xyz")
    rig("unknown extension .xyz", inp / "biped.xyz")
    shutil.copy(clean, inp / "biped_noext")
    rig("no extension", inp / "biped_noext")
    (inp / "garbage.glb").write_bytes(b"glTF\x02\x00\x00\x00" + bytes(100))
    rig("truncated .glb", inp / "garbage.glb")
    Vn = V.copy()
    Vn[5, 1] = np.nan
    rig("NaN coordinate", write_obj(inp / "nan.obj", Vn, F), quick=True)
    Vi = V.copy()
    Vi[7, 0] = np.inf
    rig("inf coordinate", write_obj(inp / "inf.obj", Vi, F))
    Fb = F.copy()
    Fb[3, 2] = len(V) + 5
    rig("face index out of range", write_obj(inp / "oor.obj", V, Fb), quick=True)
    rig("face index 0", write_obj(inp / "zero.obj", V, F, face_fmt=lambda f: f"f 0 {f[1] + 1} {f[2] + 1}"))
    rig("negative index out of range",
        write_obj(inp / "negoor.obj", V, F, face_fmt=lambda f: f"f -99999 {f[1] + 1} {f[2] + 1}"))
    n = len(V)
    rig("relative (negative) indices", write_obj(
        inp / "relneg.obj", V, F, face_fmt=lambda f: "f " + " ".join(str(int(i) - n) for i in f)),
        want="ok", same=(1.0, 0.0))
    rig("float face index", write_obj(inp / "floatidx.obj", V, F, face_fmt=lambda f: "f 1.5 2 3"))
    rig("only vertices", write_obj(inp / "verts.obj", V, F[:0]))
    (inp / "comments.obj").write_text("# nothing here\no empty\ng none\n")
    rig("only comments", inp / "comments.obj")
    rig("single triangle", write_obj(inp / "tri.obj", V[:3], [[0, 1, 2]]), want="any")
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0), indexing="ij"), -1).reshape(-1, 2)
    Vf = np.c_[g, np.zeros(len(g))]
    idx = np.arange(100).reshape(10, 10)
    Ff = np.r_[np.c_[idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()],
               np.c_[idx[:-1, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()]]
    rig("flat (coplanar) mesh", write_obj(inp / "flat.obj", Vf, Ff))
    rig("degenerate faces only", write_obj(inp / "degen.obj", V, np.c_[F[:, 0], F[:, 0], F[:, 1]]))
    rig("collinear faces only", write_obj(inp / "line.obj", np.c_[np.arange(9.0), np.zeros((9, 2))],
                                          [[i, i + 1, i + 2] for i in range(7)]))
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    rig("tetrahedron", write_obj(inp / "tet.obj", tet, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]),
        want="any")
    rig("huge coordinates 1e30", write_obj(inp / "huge.obj", V * 1e30, F), want="ok", same=(1e30, 0.0))
    rig("tiny coordinates 1e-30", write_obj(inp / "tiny.obj", V * 1e-30, F), want="ok", same=(1e-30, 0.0))
    rig("offset 1e7", write_obj(inp / "offset.obj", V + 1e7, F), want="ok", same=(1.0, 1e7))
    rig("stray vertex at 1e6", write_obj(inp / "stray.obj", np.r_[V, [[1e6, 1e6, 1e6]]], F),
        want="ok", quick=True, same=(1.0, 0.0))
    rig("UTF-8 BOM + CRLF", write_obj(inp / "bom.obj", V, F, newline="\r\n", bom=True, head="# bom"),
        want="ok", quick=True, same=(1.0, 0.0))
    polys = polygons(F)
    (inp / "quads.obj").write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
                                   + "".join("f " + " ".join(str(i + 1) for i in p) + "\n" for p in polys))
    rig(f"quads and n-gons ({sum(len(p) > 3 for p in polys)} polygons)", inp / "quads.obj",
        want="ok", same=(1.0, 0.0))
    vtvn = write_obj(inp / "vtvn.obj", V, F, head="vt 0.5 0.5\nvn 0 1 0",
                     face_fmt=lambda f: "f " + " ".join(f"{i + 1}/1/1" for i in f))
    rig("v/vt/vn face syntax", vtvn, want="ok", same=(1.0, 0.0))
    rig("inside-out (flipped faces)", write_obj(inp / "flipped.obj", V, F[:, ::-1]), want="ok",
        same=(1.0, 0.0))
    rig("duplicated faces", write_obj(inp / "dup.obj", V, np.r_[F, F]), want="ok", same=(1.0, 0.0))
    keep = rng.random(len(F)) > 0.02
    rig("open mesh (2% faces removed)", write_obj(inp / "open.obj", V, F[keep]), want="any")
    rig("two disjoint copies", write_obj(inp / "two.obj", np.r_[V, V + [3.0, 0, 0]], np.r_[F, F + len(V)]),
        want="any")
    uni = inp / "ñandú 角色 ☃"
    uni.mkdir()
    rig("unicode path", shutil.copy(clean, uni / "bípedo.obj"), want="ok", same=(1.0, 0.0),
        out=o("salida ñ ☃"))
    rig("path with spaces", shutil.copy(clean, inp / "my biped v2.obj"), want="ok", out=o("my rig"))
    trimesh.Trimesh(V, F, process=False).export(inp / "biped.ply")
    rig("binary .ply", inp / "biped.ply", want="ok", same=(1.0, 0.0))
    rig("mesh '-'", "-")

    # -- configs
    base = [str(clean), "--config"]
    weights9 = "[0.027, 0.023, 0.007, 0.046, 0.014, 0.012, 0.072, 0.005, 0.033]"

    def cfg(name, fname, text, want="error", quick=False):
        p = toml_cfg(inp, fname, text)
        rig(f"config: {name}", base[0], "--config", str(p), want=want, quick=quick, inputs=[p])

    cfg("unknown section [embeding]", "c1.toml", "[embeding]\nbeam_width = 4\n", quick=True)
    cfg("misspelled key", "c2.toml", "[embedding]\nbeam_widht = 4\n")
    cfg("top-level key", "c3.toml", "beam_width = 4\n")
    cfg("beam_width = -1", "c4.toml", "[embedding]\nbeam_width = -1\n")
    cfg('beam_width = "wide"', "c5.toml", '[embedding]\nbeam_width = "wide"\n', quick=True)
    cfg("beam_width = 4.5", "c5b.toml", "[embedding]\nbeam_width = 4.5\n")
    cfg("beam_width = true", "c5c.toml", "[embedding]\nbeam_width = true\n")
    cfg("[field] tolerance = 0", "c6.toml", "[field]\ntolerance = 0\n", quick=True)
    cfg("[field] tolerance = -0.01", "c7.toml", "[field]\ntolerance = -0.01\n")
    cfg("[field] tolerance = nan", "c7b.toml", "[field]\ntolerance = nan\n")
    cfg("[field] max_depth = 100", "c8.toml", "[field]\nmax_depth = 100\n", want="any")
    cfg("[spheres] max_spheres = 1e9", "c9.toml", "[spheres]\nmax_spheres = 1000000000\n", want="any")
    cfg("[normalize] longest_side = 0", "c10.toml", "[normalize]\nlongest_side = 0\n")
    cfg('[refine] solver = "magic"', "c11.toml", '[refine]\nsolver = "magic"\n')
    cfg("NaN weight", "c12.toml", "[discrete]\nweights = " + weights9.replace("0.027", "nan") + "\n")
    cfg("inf weight", "c12b.toml", "[discrete]\nweights = " + weights9.replace("0.027", "inf") + "\n")
    cfg("negative weight", "c13.toml", "[discrete]\nweights = " + weights9.replace("0.027", "-0.027") + "\n")
    cfg("wrong weights length", "c14.toml", "[discrete]\nweights = [0.1, 0.2]\n")
    cfg("weights as strings", "c15.toml", '[refine]\nweights = ["a", "b", "c", "d"]\n')
    cfg("not TOML", "c16.toml", "this is = not [toml\n")
    cfg("duplicate key", "c17.toml", "[field]\ntolerance = 0.003\ntolerance = 0.004\n")
    cfg("binary config", "c18.toml", rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    cfg("empty config (defaults)", "c19.toml", "", want="ok")
    rig("config: missing file", clean, "--config", str(inp / "nope.toml"))
    rig("config: a folder", clean, "--config", str(inp))

    # -- output folders
    existing = inp / "existing_file.txt"
    existing.write_text("keep me\n")
    rig("--out an existing file", clean, quick=True, out=existing)
    shutil.copy(clean, inp / "self.obj")
    rig("--out the input mesh itself", inp / "self.obj", out=inp / "self.obj")
    full = outs / "nonempty"
    full.mkdir()
    mesh_in_out = shutil.copy(clean, full / "biped.obj")
    (full / "notes.txt").write_text("mine\n")
    rig("--out a non-empty folder holding the mesh", mesh_in_out, want="ok", out=full, same=(1.0, 0.0),
        inputs=[full / "notes.txt"])
    ro = outs / "readonly"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        (ro / ".probe").write_text("x")
        (ro / ".probe").unlink()
        na = "n/a as root (chmod 500 does not stop writes)"
    except OSError:
        na = None
    rig("--out an unwritable folder", clean, out=ro, na=na)
    rig("--out a new folder under an unwritable one", clean, out=ro / "sub", na=na)
    rig("--out under /proc (unwritable as root)", clean, out=Path("/proc/rigjax-bench-out"))
    rig("--out a new folder under a file", clean, out=existing / "sub")
    rig("--out new nested folders", clean, want="ok", out=outs / "a" / "b" / "c")

    # -- templates
    def tmpl(name, fname, text, quick=False):
        p = toml_cfg(inp, fname, text)
        rig(f"template: {name}", clean, "--skeleton", str(p), quick=quick, inputs=[p])

    tmpl("one joint", "t1.toml", 'name = "one"\njoints = [{ name = "root", position = [0, 0, 0] }]\n',
         quick=True)
    tmpl("no joints", "t2.toml", 'name = "none"\njoints = []\n')
    tmpl("unknown parent", "t3.toml", 'name = "t"\njoints = [{ name = "a", position = [0, 0, 0] },\n'
         '  { name = "b", position = [0, 1, 0], parent = "zz" }]\n')
    tmpl("cycle", "t4.toml", 'name = "t"\njoints = [{ name = "a", position = [0, 0, 0], parent = "b" },\n'
         '  { name = "b", position = [0, 1, 0], parent = "a" }]\n')
    tmpl("no name", "t5.toml", 'joints = [{ name = "a", position = [0, 0, 0] },\n'
         '  { name = "b", position = [0, 1, 0], parent = "a" }]\n')
    tmpl("duplicate joint names", "t6.toml", 'name = "t"\njoints = [{ name = "a", position = [0, 0, 0] },\n'
         '  { name = "a", position = [0, 1, 0], parent = "a" }]\n')
    tmpl("NaN position", "t7.toml", 'name = "t"\njoints = [{ name = "a", position = [0, nan, 0] },\n'
         '  { name = "b", position = [0, 1, 0], parent = "a" }]\n')
    tmpl("symmetric names an unknown joint", "t8.toml",
         'name = "t"\njoints = [{ name = "a", position = [0, 0, 0] },\n'
         '  { name = "b", position = [0, 1, 0], parent = "a" }]\nsymmetric = [["b", "q"]]\n')
    tmpl("not TOML", "t9.toml", "<skeleton/>\n")
    rig("--skeleton nonsense", clean, "--skeleton", "dragon")
    rig("--skeleton missing .toml", clean, "--skeleton", str(inp / "nope.toml"))

    # -- joints (the good file is the clean rig's skeleton.out: the clean case runs first)
    qs = load_skeleton("quadruped")
    quad = write_skeleton_out(inp / "quad_skeleton.out", make_quadruped(seed=0).joints, qs.parents)
    rig("--joints for another skeleton", clean, "--joints", str(quad), quick=True, inputs=[quad])
    (inp / "garbage.out").write_bytes(b"0 1 2\nhello world\n\x00\x01")
    rig("--joints garbage", clean, "--joints", str(inp / "garbage.out"), inputs=[inp / "garbage.out"])
    rig("--joints missing", clean, "--joints", str(inp / "nope.out"))
    rig("--joints from the clean rig", clean, "--joints", str(clean_rig / "skeleton.out"), want="ok")
    cases[-1].inputs.append(clean_rig / "skeleton.out")
    nanj = inp / "nan_skeleton.out"
    rig("--joints with NaN", clean, "--joints", str(nanj), inputs=[nanj])

    # -- hints, rotations, beam width
    rig("--hint malformed", clean, "--hint", "head")
    rig("--hint unknown joint", clean, "--hint", "nosuch=0,1,0")
    rig("--hint NaN", clean, "--hint", "head=nan,1.5,0")
    rig("--hint far away", clean, "--hint", "head=100,100,100", want="any")
    rig("--hint negative radius", clean, "--hint", "head=0,1.5,0,-1")
    rig("--rotate malformed", clean, "--rotate", "y")
    rig("--rotate 0,0,0,90", clean, "--rotate", "0,0,0,90", quick=True)
    rig("--rotate y,nan", clean, "--rotate", "y,nan")
    rig("--rotate w,90", clean, "--rotate", "w,90")
    rig("--beam-width -3", clean, "--beam-width", "-3")
    rig("--beam-width abc", clean, "--beam-width", "abc")
    rig("--beam-width 1e9", clean, "--beam-width", "1000000000", want="any")

    # -- usage
    cases.append(Case("no arguments", [], kind="other"))
    cases.append(Case("rig without a mesh", ["rig"], kind="other"))
    rig("unknown flag --strict", clean, "--strict")

    # -- animate (on the clean rig)
    def anim(name, rig_dir, motion, *extra, out=None, want="error", quick=False, inputs=()):
        out = o(f"anim_{len(cases)}.glb") if out is None else out
        cases.append(Case(f"animate: {name}", ["animate", str(rig_dir), str(motion), "--out", str(out),
                                               *extra], [Path(motion), Path(rig_dir), *inputs], out,
                          "animate", want, quick))

    walk = shutil.copy(MOTION, inp / "walk.txt") if MOTION.is_file() else None
    if walk is not None:
        anim("walk.txt -> .glb", clean_rig, walk, want="ok")
        trunc = inp / "walk_truncated.txt"
        lines = Path(walk).read_text().splitlines()
        trunc.write_text("\n".join(lines[:3]) + "\n" + lines[3][: len(lines[3]) // 2] + "\n")
        anim("truncated motion line", clean_rig, trunc)
        anim("--frames 0", clean_rig, walk, "--frames", "0", quick=True)
        anim("--frames -1", clean_rig, walk, "--frames", "-1")
        anim("--frames 1e9", clean_rig, walk, "--frames", "1000000000", want="any")
        anim("--out .txt", clean_rig, walk, out=o("anim.txt"))
        part = outs / "rig_missing_files"
        anim("a rig folder missing files", part, walk)
        bad_rep = outs / "rig_bad_report"
        anim("a rig folder with a corrupt report.json", bad_rep, walk)
        bad_skel = outs / "rig_bad_skeleton"
        anim("a rig folder with a garbage skeleton.out", bad_skel, walk)
        anim("a non-rig folder", inp, walk)
    motion_bin = inp / "motion.txt"
    motion_bin.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    anim("binary motion .txt", clean_rig, motion_bin, quick=True)
    bvh_bin = inp / "garbage.bvh"
    bvh_bin.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    anim("binary .bvh", clean_rig, bvh_bin)
    (inp / "empty.bvh").write_text("")
    anim("empty .bvh", clean_rig, inp / "empty.bvh")
    (inp / "nomotion.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition "
                                      "Yposition Zposition\n}\n")
    anim("BVH without MOTION", clean_rig, inp / "nomotion.bvh")
    (inp / "short.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition "
                                   "Yposition Zposition Zrotation Xrotation Yrotation\n  End Site\n  {\n"
                                   "    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033\n"
                                   "0 0 0 0 0 0\n0 0 0\n")
    anim("BVH with a short frame line", clean_rig, inp / "short.bvh")
    anim("missing motion", clean_rig, inp / "nope.txt")

    # -- other commands
    cases.append(Case("demo --out an existing file", ["demo", "--out", str(existing), "-q"], [existing],
                      existing, "other"))
    cases.append(Case("demo --kind dragon", ["demo", "--kind", "dragon"], kind="other"))
    bad_toml = inp / "c16.toml"
    cases.append(Case("eval --config not TOML", ["eval", "--config", str(bad_toml)], [bad_toml],
                      kind="other"))
    cases.append(Case("learn discrete --config missing", ["learn", "discrete", "--config",
                                                          str(inp / "nope.toml")], kind="other"))
    lbad = toml_cfg(inp, "learn_bad.toml", '[data]\nsources = ["nonsense"]\n')
    cases.append(Case("learn refine --config bad source", ["learn", "refine", "--config", str(lbad)],
                      [lbad], kind="other"))
    return cases


def prepare_after_clean(tmp: Path) -> None:
    """Inputs derived from the clean rig (run first): damaged rig folders, a NaN skeleton.out."""
    clean_rig = tmp / "out" / "clean"
    outs = tmp / "out"
    inp = tmp / "in"
    if not (clean_rig / "report.json").is_file():
        return
    text = (clean_rig / "skeleton.out").read_text().splitlines()
    cols = text[3].split()
    cols[2] = "nan"
    text[3] = " ".join(cols)
    (inp / "nan_skeleton.out").write_text("\n".join(text) + "\n")
    for name in ("rig_missing_files", "rig_bad_report", "rig_bad_skeleton"):
        shutil.copytree(clean_rig, outs / name, dirs_exist_ok=True)
    (outs / "rig_missing_files" / "attachment.out").unlink()
    (outs / "rig_bad_report" / "report.json").write_text('{"source": ')
    (outs / "rig_bad_skeleton" / "skeleton.out").write_bytes(b"\x00garbage\n1 2\n")


# ------------------------------------------------------------------------------------------- run


def run_one(c: Case, index: int, tmp: Path, clean_joints: np.ndarray | None, mem_limit_mib: float) -> Result:
    if c.na:
        return Result(c, None, 0.0, 0.0, "", "n/a", None, c.na)
    cwd = tmp / "cwd" / str(index)
    cwd.mkdir(parents=True, exist_ok=True)
    before_in = {p: tree_hash(p) for p in c.inputs}
    before_out = tree_hash(c.out) if c.out is not None else None
    out_existed = c.out is not None and (c.out.exists() or c.out.is_symlink())
    before_files = ({q.name: tree_hash(q) for q in c.out.iterdir()}
                    if c.out is not None and c.out.is_dir() else {})
    env = {k: v for k, v in os.environ.items() if k != "RIGJAX_DEBUG"}
    err_path = cwd / "stderr.txt"
    killed = ""
    t0 = time.perf_counter()
    with open(err_path, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "rigjax.cli", *c.args], cwd=cwd, env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > c.timeout:
                killed = f"timeout {c.timeout:.0f} s"
            else:
                try:
                    rss = next(int(s.split()[1]) for s in open(f"/proc/{proc.pid}/status")
                               if s.startswith("VmRSS:")) / 1024
                except (OSError, StopIteration):
                    rss = 0.0
                if rss > mem_limit_mib:
                    killed = f"memory guard {mem_limit_mib:.0f} MiB"
            if killed:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.05)
    proc.returncode = rc = os.waitstatus_to_exitcode(status)
    secs = time.perf_counter() - t0
    mib = usage.ru_maxrss / 1024
    stderr = err_path.read_text(errors="replace")
    lines = [s for s in stderr.splitlines() if s.strip()]
    msgs = [s for s in lines if not s.startswith("[rigjax] ")]
    if rc == 2 and "usage:" in stderr:  # argparse: the usage line, then the one that says why
        first = next((s for s in reversed(lines) if "error:" in s), lines[-1])
    else:
        first = msgs[0] if msgs else (lines[0] if lines else "")
    first = first.replace(str(tmp), "$TMP")

    problems = []
    verdict = "?"
    if killed:
        problems.append(killed)
    if "Traceback" in stderr:
        problems.append("traceback")
    if rc == 0:
        verdict = "ok"
        if c.kind == "rig":
            missing = [n for n in RIG_FILES if not (c.out / n).is_file() or (c.out / n).stat().st_size == 0]
            if missing:
                problems.append(f"exit 0 without {', '.join(missing)}")
            else:
                try:
                    json.loads((c.out / "report.json").read_text())
                except (OSError, ValueError):
                    problems.append("unreadable report.json")
            for name, h in before_files.items():
                if name not in RIG_FILES and tree_hash(c.out / name) != h:
                    problems.append(f"changed {name} in --out")
        elif c.kind == "animate" and (not c.out.is_file() or c.out.stat().st_size == 0):
            problems.append("exit 0 without the output file")
    elif rc == 1:
        verdict = "error"
        if len(msgs) != 1:
            problems.append(f"{len(msgs)} stderr lines")
        if c.out is not None and tree_hash(c.out) != before_out:
            problems.append("--out written" if not out_existed else "--out changed")
    elif rc == 2 and "usage:" in stderr and "internal error" not in stderr:
        verdict = "usage"
        if c.out is not None and tree_hash(c.out) != before_out:
            problems.append("--out written")
    else:
        verdict = f"exit {rc}"
        problems.append("internal error" if rc == 2 else f"exit {rc}")
    for p, h in before_in.items():
        if tree_hash(p) != h:
            problems.append(f"input {p.name} changed")
    places = {cwd} | ({c.out.parent} if c.out is not None and c.out.parent.is_dir() else set())
    for place in places:
        try:
            left = [q.name for q in place.iterdir() if q.name.startswith(".rigjax")]
        except OSError:
            left = []
        if left:
            problems.append(f"left {left[0]}")

    note = []
    if c.want == "ok" and verdict != "ok":
        note.append("SURPRISE: valid input refused")
    if c.want == "error" and verdict == "ok":
        note.append("SURPRISE: accepted")
    if verdict == "ok" and c.kind == "rig" and c.same is not None and clean_joints is not None:
        try:
            J, _ = read_skeleton_out(c.out / "skeleton.out")
            scale, offset = c.same
            dj = float(np.max(np.linalg.norm((J - offset) / scale - clean_joints, axis=1))) / HEIGHT
            note.append(f"dj {100 * dj:.2f}%")
            if dj > 0.05:
                note.append("SURPRISE: joints off")
        except Exception as e:  # the comparison is a note, never a verdict
            note.append(f"dj ? ({type(e).__name__})")
    if rc != 0 and secs > 8 and verdict in ("error", "usage"):
        note.append("slow error")
    broken = "; ".join(problems) or None
    return Result(c, rc, secs, mib, first, verdict, broken, ", ".join(note))


def table(results: list[Result]) -> str:
    w = max(len(r.case.name) for r in results)
    head = (f"{'case':<{w}}  {'rc':>3}  {'s':>6}  {'MiB':>6}  {'verdict':<7}  {'promise':<8}  "
            "first stderr line  [problems; notes]")
    rows = [head, "-" * len(head)]
    for r in results:
        held = "n/a" if r.verdict == "n/a" else ("held" if r.broken is None else "BROKEN")
        first = r.first if len(r.first) <= 150 else r.first[:147] + "..."
        extra = "  [" + "; ".join(x for x in (r.broken, r.note) if x) + "]" if (r.broken or r.note) else ""
        rc = "-" if r.rc is None else str(r.rc)
        rows.append(f"{r.case.name:<{w}}  {rc:>3}  {r.seconds:6.1f}  {r.mib:6.0f}  {r.verdict:<7}  "
                    f"{held:<8}  {first}{extra}")
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="about 15 cases")
    ap.add_argument("--only", nargs="*", help="cases whose name contains one of these")
    ap.add_argument("--save", type=Path, help="also write the table here")
    ap.add_argument("--mem-limit", type=float, default=6144, help="kill a case above this RSS (MiB)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="rigjax-bad-inputs-"))
    try:
        cases = build_cases(tmp)
        if args.quick:
            cases = [c for c in cases if c.quick]
        if args.only:
            cases = [c for c in cases if c.name == "clean biped" or any(s in c.name for s in args.only)]
        results = []
        clean_joints = None
        for c in cases:
            r = run_one(c, len(results), tmp, clean_joints, args.mem_limit)
            if c.name == "clean biped":
                prepare_after_clean(tmp)
                if r.verdict == "ok":
                    clean_joints = read_skeleton_out(c.out / "skeleton.out")[0]
            results.append(r)
            held = "n/a" if r.verdict == "n/a" else ("held" if r.broken is None else "BROKEN")
            print(f"[{len(results)}/{len(cases)}] {c.name}: {r.verdict} {held} {r.seconds:.1f} s",
                  file=sys.stderr, flush=True)
        text = table(results)
        n_broken = sum(r.broken is not None for r in results)
        n_na = sum(r.verdict == "n/a" for r in results)
        n_surprise = sum("SURPRISE" in r.note for r in results)
        kinds = {v: sum(r.verdict == v for r in results) for v in ("ok", "error", "usage")}
        text += (f"\n\n{len(results)} cases: {len(results) - n_broken - n_na} held ({kinds['ok']} rigged/ok, "
                 f"{kinds['error']} one-line errors, {kinds['usage']} usage errors), {n_broken} broken, "
                 f"{n_na} n/a; {n_surprise} surprises; {sum(r.seconds for r in results):.0f} s in all\n")
        print(text)
        if args.save:
            args.save.write_text(text)
        return 1 if n_broken else 0
    finally:
        if args.keep:
            print(f"kept {tmp}", file=sys.stderr)
        else:
            for p in tmp.rglob("*"):  # the read-only folder (non-root) must be writable to remove
                if p.is_dir() and not p.is_symlink():
                    p.chmod(0o755)
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
