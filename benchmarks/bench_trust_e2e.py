"""End-to-end trust benchmark (issue 10) through ``rigjax.rig`` with its defaults.

Three tables and a summary for one split (configs/splits.toml; ``--split test`` only reports):

A. Cosmic Blobs of the split (upright, facing +z as given), default rig: the exact search's
   ``optimal`` flag and penalty, the beam-16 penalty on the same discretization and template, the
   chosen skeleton, the orientation's angle from the identity, ``bench_blobs.plausible()`` and the
   verdict.
B. Humanoid and four-legged characters (dev: the dev ``rigged`` models with a correspondence,
   ``rigged_more`` humanoids/quadrupeds, ``cc0_humans``; test: the test ``rigged`` models with a
   correspondence, ``rigged_test`` and ``modelsresource`` humanoids/quadrupeds). Upright rig (frame
   given: the correspondence's ``input_rotation`` or SOURCES facing, then ``up="+y", forward="+z"``)
   with ``skeleton="auto"``; then K random orientations (one of the 24 axis frames after a yaw in
   +-20 degrees about the character's up, seeded per character) applied to the vertices and rigged
   with no frame and no skeleton. Template right = the family (human; quadruped or horse). Like
   upright = the joints mapped back by the known rotation lie within 5% of the bbox diagonal of the
   upright rig's head, hands and feet (paws for four legs). Right vs ground truth (models with a
   correspondence): the head, hands and feet (a foot unmapped in the artist's rig falls back to the
   ankle) each within 10% of the bbox diagonal of the mapped artist joint or a bone of its subtree
   (the template's hand/foot/head are leaves at the extremity, the artist's at wrist/ankle/skull),
   or lying in the artist's part (its nearest mesh vertex weighted mostly to that joint's subtree:
   the fox's artist head is a leaf at the skull base, the template's at the snout).
C. Verdict. Right rigs: the upright rigs judged right (the ground-truth rule, else for humans
   ``plausible()``; four-legged characters without ground truth are skipped); an upright rig judged
   wrong is a (natural) wrong rig. Wrong rigs made on purpose from each right one: the 180-degree
   yaw partner frame given with ``rotate=`` (skeleton auto), another axis frame (the random rig's
   axis runner-up mapped to the upright frame; skeleton auto), the other template given, beam
   width 1, and hints forcing the hands onto the ankles (the toe-tip feet are out of the search's
   reach; four legs: head and tail swapped, which the search refuses on dev: an error). A forced
   rig counts as wrong only if a head/hand/foot moved by more than 10% of the bbox diagonal (the
   wrong template always counts). Catch rate = doubtful among wrong, false alarms = doubtful among
   right; a forced rig that raises a RigError is listed apart (not a rig).

Rig results are pickled in ``--cache`` keyed by the mesh file, the rotation applied, the rig options
and a hash of the rigging modules and configs (``RIG_CODE``: a change there recomputes). Progress
goes to stderr.

    python benchmarks/bench_trust_e2e.py --split dev [--quick] [--seed 0] [--k 2] [--cache DIR]
        [--json rows.json]
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import pickle
import re
import sys
import time
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from bench_blobs import plausible as blob_plausible  # benchmarks/ is sys.path[0] when run as a script

import rigjax
from rigjax import pipeline
from rigjax._cache import enable_compilation_cache
from rigjax._config import packaged, read_toml, splits
from rigjax.errors import EmbeddingError, RigError
from rigjax.evaluate import load_ground_truth
from rigjax.geometry import axis_vector, point_segment_distances
from rigjax.mesh import load_mesh, mesh_from_arrays
from rigjax.orient import angle_between, axis_angle, axis_rotations, frame_rotation, yaw
from rigjax.params import default_options
from rigjax.search import discrete_embed
from rigjax.skeleton import load_skeleton, reduce_skeleton

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT.parent / "shared" / "corpus"
EXTRA = {k: splits()[k]["corpora"][0] for k in ("dev", "test")}  # the artist-rig corpus (configs/splits.toml)
HUMAN_ENDS = ("head", "lhand", "rhand", "lfoot", "rfoot")
FOUR_ENDS = ("head", "lffoot", "rffoot", "lhfoot", "rhfoot")
LIKE_TOL, RIGHT_TOL, DIFFER_TOL = 0.05, 0.10, 0.10  # fractions of the bbox diagonal
FORCED = ("flip180", "axis", "template", "beam1", "hints")


def log(msg: str) -> None:
    print(f"[e2e {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def family(template: str | None) -> str | None:
    return None if template is None else "human" if template == "human" else "quadruped"


# --------------------------------------------------------------------------- the characters


@dataclass
class Character:
    name: str
    path: Path
    family: str  # "human" | "quadruped"
    R_up: np.ndarray  # (3, 3): V @ R_up.T stands y-up facing +z
    gt: str | None  # correspondence model name


def _cfg_rotation(cfg: dict) -> np.ndarray:
    rot = cfg.get("input_rotation", {})
    if "matrix" in rot:
        return np.asarray(rot["matrix"], dtype=np.float64)
    if "axis" in rot:
        return axis_angle(axis_vector(str(rot["axis"])), float(rot["degrees"]))
    return frame_rotation(cfg.get("up", "+y"), cfg.get("facing", "+z"))


def _sources_rows(folder: Path):
    """(folder name, class, facing, up) of the humanoid / quadruped rows of SOURCES.md."""
    for line in (folder / "SOURCES.md").read_text().splitlines():
        c = [x.strip() for x in line.split("|")]
        if len(c) > 9 and c[2] in ("humanoid", "quadruped"):
            facing, up = (s.strip().lower() for s in c[8].split("/"))
            yield c[1], c[2], facing, up


def characters(split: str) -> list[Character]:
    sp = splits()[split]
    corr = {}
    for p in sorted(packaged("correspondence").glob("*.toml")):
        cfg = read_toml(p)
        if cfg.get("template"):
            corr[p.stem] = cfg
    out = []
    for model in sp.get("rigged", []):
        if model in corr and corr[model].get("corpus", "rigged") == "rigged":
            cfg = corr[model]
            out.append(Character(model, CORPUS / "rigged" / cfg["gt_mesh"], family(cfg["template"]),
                                 _cfg_rotation(cfg), model))
    extra = CORPUS / EXTRA[split]
    for name, cls, facing, up in _sources_rows(extra):
        if name in corr and corr[name].get("corpus") == EXTRA[split]:
            cfg = corr[name]
            out.append(Character(name, extra / cfg["gt_mesh"], family(cfg["template"]), _cfg_rotation(cfg),
                                 name))
        else:
            (path,) = sorted((extra / name).glob("*.bind.obj"))
            fam = "human" if cls == "humanoid" else "quadruped"
            out.append(Character(name, path, fam, frame_rotation(up, facing), None))
    if split == "dev":
        for rel in sp["meshes"]:
            if rel.startswith("cc0_humans/") and "half" not in rel:  # the half bodies are modelling halves
                out.append(Character(Path(rel).stem, CORPUS / rel, "human", np.eye(3), None))
    else:
        cases = json.loads((CORPUS / "modelsresource" / "cases.json").read_text())["cases"]
        for c in cases:
            if c["class"] in ("biped", "quadruped"):
                out.append(Character(f"mr_{c['id']}", CORPUS / "modelsresource" / c["file"],
                                     "human" if c["class"] == "biped" else "quadruped",
                                     frame_rotation(c.get("up", "+y"), c.get("faces_toward", "+z")), None))
    return out


def blobs(split: str) -> list[Path]:
    return [CORPUS / rel for rel in splits()[split]["meshes"] if rel.startswith("cosmic_blobs/")]


# --------------------------------------------------------------------------- caches


#: The modules and configs a rig's joints and verdict depend on (not output, preview or motion code,
#: which other work edits often): part of the cache key.
RIG_CODE = ("pipeline", "mesh", "field", "spheres", "graph", "search", "penalties", "refine", "skin",
            "orient", "verdict", "template_select", "skeleton", "params", "geometry", "_config", "_x64")


def _code_version() -> str:
    h = hashlib.sha1()
    files = [ROOT / "rigjax" / f"{m}.py" for m in RIG_CODE]
    files += [ROOT / "configs" / "stages.toml", *(ROOT / "configs" / "skeletons").glob("*.toml"),
              *(ROOT / "configs" / "penalties").rglob("*.toml")]
    for p in sorted(f for f in files if f.is_file()):
        h.update(str(p.relative_to(ROOT)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _plain(x):
    """The report with mappings as dicts and tuples as lists (picklable; arrays kept)."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray | np.generic | str | int | float | bool) or x is None:
        return x
    return str(x)


class Cache:
    """Pickled results in a folder, keyed by a JSON-able description."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.version = _code_version()
        self.hits = self.misses = 0

    def get(self, key, compute):
        blob = json.dumps([self.version, key], sort_keys=True, default=str)
        f = self.folder / (hashlib.sha1(blob.encode()).hexdigest() + ".pkl")
        if f.exists():
            self.hits += 1
            return pickle.loads(f.read_bytes())
        self.misses += 1
        out = compute()
        tmp = f.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(out))
        tmp.replace(f)
        return out


def memoize_discretize(keep: int = 3) -> None:
    """Share the discretization of identical meshes between rigjax.rig calls (in memory only; the
    stage is deterministic, so results do not change): the upright, wrong-template, beam and hint
    rigs of a character all discretize the same upright mesh."""
    inner = pipeline.discretize
    memo: collections.OrderedDict = collections.OrderedDict()

    def discretize(mesh, **kw):
        key = hashlib.sha1(np.ascontiguousarray(mesh.vertices).tobytes()
                           + np.ascontiguousarray(mesh.faces).tobytes() + repr(sorted(kw.items())).encode()
                           ).hexdigest()
        if key not in memo:
            memo[key] = inner(mesh, **kw)
            while len(memo) > keep:
                memo.popitem(last=False)
        memo.move_to_end(key)
        return memo[key]

    pipeline.discretize = discretize


def _rkey(R) -> list | None:
    return None if R is None else np.round(np.asarray(R, dtype=np.float64), 9).tolist()


def rig_cached(cache: Cache, path: Path, M, V=None, F=None, **kw) -> dict:
    """``rigjax.rig`` of ``(V, F)`` (the mesh of ``path`` turned by ``M``; the file itself when V is
    None) as a plain dict: skeleton, names, parents, joints (the given mesh's frame),
    joints_normalized, report, seconds; or ``{"error": ...}``."""
    key = {"path": str(path), "M": _rkey(M),
           **{k: (_rkey(v) if isinstance(v, np.ndarray) else v) for k, v in kw.items()}}

    def compute():
        t0 = time.perf_counter()
        try:
            r = rigjax.rig(path if V is None else (V, F), **kw)
        except RigError as e:
            return {"error": f"{type(e).__name__}: {str(e).splitlines()[0]}",
                    "seconds": time.perf_counter() - t0}
        return {"skeleton": r.skeleton.name, "names": tuple(r.names), "parents": r.parents,
                "joints": np.asarray(r.joints), "joints_normalized": np.asarray(r.joints_normalized),
                "report": _plain(r.report), "seconds": time.perf_counter() - t0}

    return cache.get(key, compute)


# --------------------------------------------------------------------------- checks


def ends(names) -> tuple[str, ...]:
    return HUMAN_ENDS if "lhand" in names else FOUR_ENDS


def end_distance(a: dict, b: dict, Ma=None, Mb=None) -> float:
    """Largest head/hand/foot distance between two rigs (joints turned back by ``Ma`` / ``Mb``:
    ``J @ M``); inf when the rigs are of different families."""
    if ends(a["names"]) != ends(b["names"]):
        return np.inf
    Ja = a["joints"] if Ma is None else a["joints"] @ Ma
    Jb = b["joints"] if Mb is None else b["joints"] @ Mb
    ia, ib = {n: i for i, n in enumerate(a["names"])}, {n: i for i, n in enumerate(b["names"])}
    return float(max(np.linalg.norm(Ja[ia[n]] - Jb[ib[n]]) for n in ends(a["names"])))


def human_plausible(res: dict) -> tuple[bool, str]:
    """bench_blobs.plausible on a cached rig (its normalized frame is the upright frame)."""
    if res["skeleton"] != "human":
        return False, f"template {res['skeleton']}"
    names = list(res["names"])
    r = SimpleNamespace(joints_normalized=res["joints_normalized"],
                        skeleton=SimpleNamespace(index=names.index))
    return blob_plausible(r)


class GroundTruthCheck:
    """The ground-truth rule of table B (see the module text)."""

    def __init__(self, model: str):
        cfg = read_toml(packaged("correspondence", model + ".toml"))
        corpus = CORPUS / cfg.get("corpus", "rigged")
        gt = load_ground_truth(model, corpus)
        self.gt = gt
        self.diag = float(np.linalg.norm(np.ptp(gt.vertices, axis=0)))
        js = json.loads((corpus / cfg["gt_skeleton"]).read_text())["skins"][0]["joints"]
        names = [j["name"] for j in js]
        self.parents = [names.index(j["parent"]) if j.get("parent") else -1 for j in js]
        self.names = names

    def _subtree(self, name: str) -> set[int]:
        i = self.names.index(name)
        members, frontier = {i}, [i]
        while frontier:
            kids = [k for k, p in enumerate(self.parents) if p in frontier]
            members.update(kids)
            frontier = kids
        return members

    def _in_part(self, point, name: str) -> bool:
        """The mesh vertex nearest ``point`` is weighted mostly to ``name`` or a joint below it."""
        v = int(np.argmin(np.linalg.norm(self.gt.vertices - point, axis=1)))
        w = self.gt.weights[v]
        if not w.max() > 0:
            return False
        part = {self.names[k] for k in self._subtree(name)}
        return self.gt.names[int(np.argmax(w))] in part

    def _segments(self, name: str):
        i = self.names.index(name)
        members = self._subtree(name)
        P = np.asarray(self.gt.all_joints)
        A, B = [P[i]], [P[i]]
        for k in members:
            if k != i and self.parents[k] in members:
                A.append(P[self.parents[k]])
                B.append(P[k])
        return np.array(A), np.array(B)

    def errors(self, names, joints_gt_frame) -> dict[str, float] | None:
        """{end joint: distance / bbox diagonal, 0 when the joint lies in the artist's part (its
        nearest vertex weighted mostly to that joint's subtree)}; None when the rig's family is not
        the model's."""
        if family(self.gt.template) != ("human" if "lhand" in names else "quadruped"):
            return None
        idx = {n: i for i, n in enumerate(names)}
        corr = self.gt.correspondence
        out = {}
        for t in ends(names):
            m = corr.get(t) or (corr.get(t.replace("foot", "ankle")) if t in ("lfoot", "rfoot") else None)
            if m is None:
                continue
            A, B = self._segments(m)
            p = np.asarray(joints_gt_frame[idx[t]], dtype=np.float64)
            d = point_segment_distances(p[None], A, B).min()
            out[t] = 0.0 if self._in_part(p, m) else float(d / self.diag)
        return out

    def right(self, names, joints_gt_frame) -> tuple[bool, float]:
        e = self.errors(names, joints_gt_frame)
        if not e:
            return False, np.inf
        worst = max(e.values())
        return worst <= RIGHT_TOL, worst


def snap_axis(R) -> np.ndarray:
    Q = axis_rotations()
    return Q[int(np.argmax([np.trace(q.T @ R) for q in Q]))]


def reason_key(reason: str) -> str:
    return re.sub(r" \(.*\)$", "", reason)


def status(res: dict) -> str:
    return "error" if "error" in res else res["report"]["verdict"]["status"]


# --------------------------------------------------------------------------- A. Cosmic Blobs


def table_a(paths, cache: Cache) -> list[dict]:
    opts = default_options()
    rows = []
    for path in paths:
        log(f"A {path.stem}")
        res = rig_cached(cache, path, None)
        row = {"table": "A", "model": path.stem, "seconds": res["seconds"]}
        if "error" in res:
            rows.append({**row, "error": res["error"]})
            continue
        rep = res["report"]
        R = rep.get("rotation")

        def beam16(R=R, skel=res["skeleton"], path=path):
            m = load_mesh(path, params=opts.normalize)
            work = m if R is None else mesh_from_arrays(m.input_vertices @ np.asarray(R).T, m.faces,
                                                        source=m.source, params=opts.normalize)
            disc = pipeline.discretize(work, field=opts.field, medial=opts.medial, spheres=opts.spheres)
            t0 = time.perf_counter()
            try:
                e = discrete_embed(disc.graph, reduce_skeleton(load_skeleton(skel)),
                                   np.asarray(opts.weights.discrete), beam_width=16, params=opts.embedding,
                                   fallback=False)
                return {"penalty": float(e.penalty), "seconds": time.perf_counter() - t0}
            except EmbeddingError:
                return {"penalty": np.inf, "seconds": time.perf_counter() - t0}

        b16 = cache.get({"beam16": str(path), "R": _rkey(R), "skeleton": res["skeleton"]}, beam16)
        ok, why = human_plausible(res)
        d = rep["discrete"]
        rows.append({
            **row, "optimal": d.get("optimal"), "penalty": float(d["penalty"]),
            "lower_bound": d.get("lower_bound"), "beam16": b16["penalty"], "skeleton": res["skeleton"],
            "angle": angle_between(np.asarray(rep["orientation"]["R"]), np.eye(3)),
            "plausible": ok, "why": why, "verdict": rep["verdict"]["status"],
            "reasons": rep["verdict"]["reasons"], "discrete_s": rep["timings"].get("discrete"),
        })
    return rows


def print_a(rows) -> None:
    print("A. Cosmic Blobs, default rig (skeleton auto, orientation auto, exact search)")
    head = (f"{'model':<8s} {'optimal':>7s} {'penalty':>8s} {'bound':>8s} {'beam16':>8s} {'skel':<9s} "
            f"{'angle':>5s} {'disc s':>6s} {'plausible':<22s} verdict")
    print(head)
    print("-" * len(head))
    for r in rows:
        if "error" in r:
            print(f"{r['model']:<8s} ERROR {r['error']}")
            continue
        lb = r["lower_bound"]
        print(f"{r['model']:<8s} {str(r['optimal']):>7s} {r['penalty']:8.4f} "
              f"{(lb if lb is not None else float('nan')):8.4f} {r['beam16']:8.4f} {r['skeleton']:<9s} "
              f"{r['angle']:5.1f} {r['discrete_s'] or 0:6.2f} "
              f"{('yes' if r['plausible'] else 'no: ' + r['why']):<22s} "
              f"{r['verdict']}{'' if not r['reasons'] else ': ' + '; '.join(map(reason_key, r['reasons']))}")
    ok = [r for r in rows if "error" not in r]
    print(f"-> optimal {sum(r['optimal'] is True for r in ok)}/{len(rows)}; beam-16 worse than the default "
          f"on {sum(r['beam16'] > r['penalty'] + 1e-9 for r in ok)}; human chosen "
          f"{sum(r['skeleton'] == 'human' for r in ok)}/{len(rows)}; upright (angle < 30) "
          f"{sum(r['angle'] < 30 for r in ok)}/{len(rows)}; plausible "
          f"{sum(r['plausible'] for r in ok)}/{len(rows)};"
          f" doubtful {sum(r['verdict'] != 'ok' for r in ok)}/{len(rows)} "
          f"(of the plausible: {sum(r['verdict'] != 'ok' and r['plausible'] for r in ok)})")


# --------------------------------------------------------------------------- B and C


def random_frames(name: str, seed: int, k: int) -> list[np.ndarray]:
    """K rotations M (rig ``V_up @ M.T``): a yaw in +-20 degrees about the character's up, then one of
    the 24 axis frames; seeded by (seed, name) so a subset run draws the same frames."""
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    Q = axis_rotations()
    return [Q[rng.integers(24)] @ yaw(rng.uniform(-20.0, 20.0)) for _ in range(k)]


def run_character(ch: Character, cache: Cache, seed: int, k: int) -> dict:
    opts = default_options()
    m = load_mesh(ch.path, params=opts.normalize)
    V_up = m.input_vertices @ ch.R_up.T
    F = m.faces
    diag = float(np.linalg.norm(np.ptp(V_up, axis=0)))
    gtc = GroundTruthCheck(ch.gt) if ch.gt else None
    row: dict = {"table": "B", "model": ch.name, "family": ch.family, "gt": ch.gt is not None, "diag": diag}
    t0 = time.perf_counter()

    def rig(M, **kw):
        V = V_up if M is None else V_up @ M.T
        key_M = ch.R_up if M is None else M @ ch.R_up
        return rig_cached(cache, ch.path, key_M, V, F, **kw)

    up = rig(None, skeleton="auto", up="+y", forward="+z")
    row["upright"] = _summary(up)
    if "error" not in up:
        row["upright"]["template_right"] = family(up["skeleton"]) == ch.family
        if gtc:
            ok, worst = gtc.right(up["names"], up["joints"] @ ch.R_up)
            row["upright"].update(gt_right=ok, gt_worst=worst)
    rand = []
    for M in random_frames(ch.name, seed, k):
        r = rig(M)
        s = _summary(r)
        s["M"] = M
        if "error" not in r:
            s["template_right"] = family(r["skeleton"]) == ch.family
            s["angle_err"] = angle_between(np.asarray(r["report"]["orientation"]["R"]), M.T)
            if "error" not in up:
                s["like_upright"] = end_distance(r, up, Ma=M) <= LIKE_TOL * diag
                s["like_dist"] = end_distance(r, up, Ma=M) / diag
            if gtc:
                s["gt_right"], s["gt_worst"] = gtc.right(r["names"], r["joints"] @ M @ ch.R_up)
            ar = r["report"]["orientation"].get("axis_runner_up")
            s["axis_runner_up"] = None if ar is None else snap_axis(np.asarray(ar) @ M)
        rand.append(s)
    row["random"] = rand
    # C. the verdict on right and wrong rigs
    c: list[dict] = []
    row["verdict_rows"] = c
    if "error" in up:
        row["seconds"] = time.perf_counter() - t0
        return row
    if gtc:
        right, why = row["upright"]["gt_right"], f"worst end {100 * row['upright']['gt_worst']:.1f}% (GT)"
    elif ch.family == "human":
        right, why = human_plausible(up)
        why = "plausible" if right else f"implausible: {why}"
    else:
        right, why = None, "no ground truth (four legs): skipped"
    row["upright"]["label_why"] = why
    if right is None:
        row["seconds"] = time.perf_counter() - t0
        return row
    c.append({"kind": "upright", "label": "right" if right else "wrong", "status": status(up),
              "reasons": up["report"]["verdict"]["reasons"], "why": why,
              "signals": up["report"]["verdict"].get("signals")})
    if right:
        other = next((s["axis_runner_up"] for s in rand if s.get("axis_runner_up") is not None), None)
        family_R = (np.eye(3), yaw(180.0))
        if other is None or min(angle_between(other, Fr) for Fr in family_R) < 45.0:
            other = axis_angle((1.0, 0.0, 0.0), 90.0)  # lying on its back
        skel = up["skeleton"]
        hints = _forced_hints(up)
        forced = {
            "flip180": rig(None, rotate=yaw(180.0)),
            "axis": rig(None, rotate=other),
            "template": rig(None, skeleton="quadruped" if ch.family == "human" else "human",
                            up="+y", forward="+z"),
            "beam1": rig(None, skeleton=skel, up="+y", forward="+z", beam_width=1),
            "hints": rig(None, skeleton=skel, up="+y", forward="+z", hints=hints),
        }
        row["forced_seconds"] = sum(res["seconds"] for res in forced.values())
        for kind, res in forced.items():
            if "error" in res:
                c.append({"kind": kind, "label": "error", "status": "error", "reasons": [],
                          "why": res["error"]})
                continue
            dist = end_distance(res, up)
            wrong = kind == "template" or dist > DIFFER_TOL * diag
            c.append({"kind": kind, "label": "wrong" if wrong else "same", "status": status(res),
                      "seconds": res["seconds"],
                      "reasons": res["report"]["verdict"]["reasons"],
                      "signals": res["report"]["verdict"].get("signals"),
                      "why": "other template" if kind == "template"
                      else f"ends moved {100 * dist / diag:.1f}%"})
    row["seconds"] = time.perf_counter() - t0
    return row


def _forced_hints(up: dict) -> dict:
    J = {n: tuple(map(float, p)) for n, p in zip(up["names"], up["joints"])}
    if "lhand" in J:  # the ankles: no arm path reaches the toe-tip feet within the search budget
        return {"lhand": J["lankle"], "rhand": J["rankle"]}
    return {"head": J["tail"], "tail": J["head"]}


def _summary(res: dict) -> dict:
    if "error" in res:
        return {"error": res["error"], "seconds": res["seconds"]}
    rep = res["report"]
    return {"skeleton": res["skeleton"], "status": rep["verdict"]["status"],
            "reasons": rep["verdict"]["reasons"],
            "optimal": rep["discrete"].get("optimal"), "penalty": float(rep["discrete"]["penalty"]),
            "seconds": res["seconds"]}


def _yn(x) -> str:
    return "-" if x is None else "yes" if x else "no"


def print_b(rows) -> None:
    print("\nB. Orientation + template (upright: frame given, skeleton auto; random: nothing given)")
    head = (f"{'model':<32s} {'fam':<5s} {'upright skel':<12s} {'GT right':<13s} {'verdict':<8s} | "
            "random: err deg, skel, like upright (ends moved % of diag), GT right, verdict")
    print(head)
    print("-" * len(head))
    for r in rows:
        u = r["upright"]
        if "error" in u:
            line = f"{r['model']:<32s} {r['family'][:5]:<5s} ERROR {u['error']:<40s}"
        else:
            gt = "-" if not r["gt"] else f"{_yn(u.get('gt_right'))} {100 * u['gt_worst']:5.1f}%"
            line = (f"{r['model']:<32s} {r['family'][:5]:<5s} {u['skeleton']:<12s} {gt:<13s} "
                    f"{u['status']:<8s}")
        parts = []
        for s in r["random"]:
            if "error" in s:
                parts.append("ERROR " + s["error"][:40])
                continue
            like = f"{_yn(s.get('like_upright'))} {100 * s.get('like_dist', np.inf):.0f}%"
            parts.append(f"{s['angle_err']:5.1f} {s['skeleton'][:5]:<5s} {like:<9s} "
                         f"{_yn(s.get('gt_right')):<3s} "
                         f"{s['status'][:4]}")
        print(line + " | " + " | ".join(parts))
    up = [r["upright"] for r in rows]
    rnd = [s for r in rows for s in r["random"]]
    n_up_t = sum(bool(u.get("template_right")) for u in up)
    n_rnd_t = sum(bool(s.get("template_right")) for s in rnd)
    n_like = sum(bool(s.get("like_upright")) for s in rnd)
    n_or = sum(s.get("angle_err", np.inf) < 30 for s in rnd)
    gt_rows = [r for r in rows if r["gt"]]
    gt_up = sum(bool(r["upright"].get("gt_right")) for r in gt_rows)
    gt_rnd = sum(bool(s.get("gt_right")) for r in gt_rows for s in r["random"])
    n_gt_rnd = sum(len(r["random"]) for r in gt_rows)
    print(f"-> template right: upright {n_up_t}/{len(up)} = {_pct(n_up_t, len(up))}, "
          f"random {n_rnd_t}/{len(rnd)} "
          f"= {_pct(n_rnd_t, len(rnd))}; random frame found (err < 30 deg) {n_or}/{len(rnd)}; rigged like "
          f"upright {n_like}/{len(rnd)} = {_pct(n_like, len(rnd))}")
    print(f"-> with ground truth ({len(gt_rows)} models): right upright {gt_up}/{len(gt_rows)} = "
          f"{_pct(gt_up, len(gt_rows))}, right random {gt_rnd}/{n_gt_rnd} = {_pct(gt_rnd, n_gt_rnd)}")
    for fam in ("human", "quadruped"):
        sel = [r for r in rows if r["family"] == fam]
        rs = [s for r in sel for s in r["random"]]
        n_t = sum(bool(r["upright"].get("template_right")) for r in sel)
        print(f"   {fam:<9s}: upright template {n_t}/{len(sel)},"
              f" random template {sum(bool(s.get('template_right')) for s in rs)}/{len(rs)}, like upright "
              f"{sum(bool(s.get('like_upright')) for s in rs)}/{len(rs)}")


def _pct(a, b) -> str:
    return f"{100 * a / b:.0f}%" if b else "-"


def print_c(rows, blob_rows) -> None:
    print("\nC. Verdict (d = doubtful; right rigs should be ok, wrong ones doubtful)")
    head = f"{'model':<32s} {'upright':<14s} " + " ".join(f"{k:<10s}" for k in FORCED)
    print(head)
    print("-" * len(head))
    allc = []
    for r in rows:
        c = r["verdict_rows"]
        if not c:
            why = r["upright"].get("label_why", r["upright"].get("error", ""))
            print(f"{r['model']:<32s} skipped ({why})")
            continue
        allc += [{**x, "model": r["model"]} for x in c]
        by = {x["kind"]: x for x in c}
        u = by["upright"]
        cell = lambda x: "-" if x is None else (  # noqa: E731
            "err" if x["label"] == "error" else f"{x['label'][:5]}/{'d' if x['status'] != 'ok' else 'ok'}")
        print(f"{r['model']:<32s} {cell(u):<14s} " + " ".join(f"{cell(by.get(k)):<10s}" for k in FORCED))
    right = [x for x in allc if x["label"] == "right"]
    wrong = [x for x in allc if x["label"] == "wrong"]
    errs = [x for x in allc if x["label"] == "error"]
    same = [x for x in allc if x["label"] == "same"]
    caught = [x for x in wrong if x["status"] != "ok"]
    fa = [x for x in right if x["status"] != "ok"]
    geo = [x for x in wrong if any(reason_key(y) != "the search is not proved optimal" for y in x["reasons"])]
    print(f"{'kind':<10s} {'wrong':>5s} {'caught':>6s} {'same':>5s} {'error':>5s}")
    for k in ("upright", *FORCED):
        w = [x for x in wrong if x["kind"] == k]
        print(f"{k:<10s} {len(w):5d} {sum(x['status'] != 'ok' for x in w):6d} "
              f"{sum(x['kind'] == k for x in same):5d} {sum(x['kind'] == k for x in errs):5d}")
    print(f"-> catch rate {len(caught)}/{len(wrong)} = {_pct(len(caught), len(wrong))} "
          f"(without the 'not proved "
          f"optimal' reason: {len(geo)}/{len(wrong)} = {_pct(len(geo), len(wrong))}); false alarms {len(fa)}/"
          f"{len(right)} = {_pct(len(fa), len(right))}; forced rigs that raised a RigError: {len(errs)}; "
          f"forced rigs equal to the right one (not counted): {len(same)}")
    for what, sel in (("wrong rigs", wrong), ("right rigs (false alarms)", right)):
        cnt = collections.Counter(reason_key(y) for x in sel for y in x["reasons"])
        print(f"   reasons on {what}: " + ("; ".join(f"{n}x {k}" for k, n in cnt.most_common(8)) or "none"))
    for x in fa:
        print(f"   false alarm: {x['model']}: {'; '.join(x['reasons'])}")
    for x in wrong:
        if x["status"] == "ok":
            print(f"   missed: {x['model']} {x['kind']} ({x['why']})")
    for x in errs:
        print(f"   error: {x['model']} {x['kind']}: {x['why']}")
    rr, rw = [], []  # random-orientation rigs of table B (default rigs: not in the rates above)
    for r in rows:
        up_right = any(x["kind"] == "upright" and x["label"] == "right" for x in r["verdict_rows"])
        for x in r["random"]:
            if "error" in x:
                continue
            if r["gt"]:
                (rr if x.get("gt_right") else rw).append(x)
            elif not x.get("template_right"):
                rw.append(x)
            elif up_right and x.get("like_upright"):
                rr.append(x)
    d_rr, d_rw = sum(x["status"] != "ok" for x in rr), sum(x["status"] != "ok" for x in rw)
    top = collections.Counter(reason_key(y) for x in rr for y in x["reasons"]).most_common(5)
    print(f"   random-orientation rigs of B (not in the rates): doubtful on {d_rr}/{len(rr)} right (GT rule, "
          f"else like a right upright rig), {d_rw}/{len(rw)} wrong (GT rule, else wrong template); reasons "
          "on the right ones: " + ("; ".join(f"{n}x {k}" for k, n in top) or "none"))
    pl = [r for r in blob_rows if r.get("plausible")]
    if blob_rows:
        print(f"   Cosmic Blobs default rigs (table A, not in the rates): doubtful on "
              f"{sum(r['verdict'] != 'ok' for r in pl)}/{len(pl)} plausible, "
              f"{sum(r.get('verdict', 'ok') != 'ok' for r in blob_rows if not r.get('plausible'))}/"
              f"{len(blob_rows) - len(pl)} implausible")


# --------------------------------------------------------------------------- main


def _jsonable(x):
    return pipeline._jsonable(x)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", choices=("dev", "test"), required=True,
                    help="dev for development; test only for the final figure (never tune on it)")
    ap.add_argument("--quick", action="store_true", help="a handful of characters (debugging)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--k", type=int, default=2, help="random orientations per character (default 2)")
    ap.add_argument("--cache", default="/tmp/rigjax-trust-e2e-cache")
    ap.add_argument("--json", help="write every row to this JSON file")
    ap.add_argument("--per-family", type=int, default=0,
                    help="at most this many characters per family, evenly spread over the sorted list "
                    "(0: all; chosen before any result is seen)")
    ap.add_argument("--only", nargs="*", help="only these characters (names as printed; debugging a change)")
    ap.add_argument("--no-blobs", action="store_true", help="skip table A")
    args = ap.parse_args()
    if not CORPUS.is_dir():
        print("needs ../shared/corpus", file=sys.stderr)
        return 2
    enable_compilation_cache()
    memoize_discretize()
    cache = Cache(args.cache)
    chars = characters(args.split)
    bl = blobs(args.split)
    if args.quick:
        chars = [c for c in chars if c.family == "human"][:2] + [c for c in chars if c.family != "human"][:2]
        bl = bl[:2]
    if args.per_family > 0:
        picked = []
        for fam in sorted({c.family for c in chars}):
            group = sorted((c for c in chars if c.family == fam), key=lambda c: c.name)
            n = min(args.per_family, len(group))
            picked += [group[int(i * len(group) / n)] for i in range(n)]
        chars = picked
    if args.only:
        chars = [c for c in chars if c.name in set(args.only)]
    if args.no_blobs:
        bl = []
    t0 = time.perf_counter()
    a = table_a(bl, cache)
    t_a = time.perf_counter() - t0
    rows = []
    for i, ch in enumerate(chars):
        log(f"B/C {i + 1}/{len(chars)} {ch.name}")
        rows.append(run_character(ch, cache, args.seed, args.k))
    t_all = time.perf_counter() - t0
    print_a(a)
    print_b(rows)
    print_c(rows, a)
    comp_a = sum(r["seconds"] for r in a)
    comp_b = sum(_rig_seconds(r) for r in rows)
    print(f"\nwall {t_all:.0f} s here (cache: {cache.hits} hits, {cache.misses} computed); rig time if "
          f"nothing were cached: blobs {comp_a:.0f} s ({comp_a / max(len(a), 1):.0f} s each), characters "
          f"{comp_b:.0f} s ({comp_b / max(len(rows), 1):.0f} s each)")
    if args.json:
        Path(args.json).write_text(json.dumps(_jsonable({"A": a, "B": rows}), indent=1) + "\n")
    log(f"done in {t_all:.0f} s (A {t_a:.0f} s)")
    return 0


def _rig_seconds(row: dict) -> float:
    s = row["upright"].get("seconds", 0.0) + sum(x.get("seconds", 0.0) for x in row["random"])
    return s + row.get("forced_seconds", 0.0)


if __name__ == "__main__":
    sys.exit(main())
