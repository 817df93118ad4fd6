"""Many characters: the batch runner (process pool, Dask LocalCluster), bad files, crashes, resume."""

import dataclasses
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import rigjax
from rigjax import batch
from rigjax.cli import main
from rigjax.io.pinocchio import read_skeleton_out
from rigjax.procedural import make_biped

NAMES = ["char0", "char1", "char2"]


def _write_obj(path: Path, V, F) -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("meshes")
    out = []
    for seed, name in enumerate(NAMES):
        c = make_biped(seed=seed, segments=16)
        out.append(_write_obj(d / f"{name}.obj", c.vertices, c.faces))
    return out


@pytest.fixture(scope="module")
def one_by_one(meshes, tmp_path_factory) -> Path:
    """The reference: each mesh rigged on its own with rigjax.rig and Rig.save."""
    rigjax.enable_compilation_cache()  # as the command line and the workers have it: compile once
    d = tmp_path_factory.mktemp("one_by_one")
    for p in meshes:
        rigjax.rig(p, "human").save(d / p.stem)
    return d


@pytest.fixture
def bad_file(tmp_path) -> Path:
    p = tmp_path / "bad" / "broken.obj"
    p.parent.mkdir()
    p.write_text("this is not a mesh\n")
    return p


def _assert_same_rigs(a: Path, b: Path, names) -> None:
    for n in names:
        ja, pa = read_skeleton_out(a / n / "skeleton.out")
        jb, pb = read_skeleton_out(b / n / "skeleton.out")
        np.testing.assert_array_equal(pb, pa)
        np.testing.assert_allclose(jb, ja, rtol=0, atol=1e-9, err_msg=n)
        wa, wb = np.loadtxt(a / n / "attachment.out"), np.loadtxt(b / n / "attachment.out")
        np.testing.assert_allclose(wb, wa, rtol=0, atol=1e-9, err_msg=n)


def _summary(out: Path) -> dict[str, dict]:
    doc = json.loads((out / "summary.json").read_text())
    lines = [json.loads(ln) for ln in (out / "summary.jsonl").read_text().splitlines()]
    assert sorted(r["name"] for r in lines) == sorted(r["name"] for r in doc["characters"])
    assert doc["pending"] == 0 and doc["total"] == len(doc["characters"])
    return {r["name"]: r for r in doc["characters"]}


def test_expand_and_unique_names(tmp_path, meshes):
    other = tmp_path / "other"
    other.mkdir()
    twin = _write_obj(other / "char0.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    (other / "notes.txt").write_text("not a mesh")
    folder = meshes[0].parent
    got = batch.expand_meshes([folder, str(folder / "char*.obj"), other, tmp_path / "missing.obj"])
    assert got == [*meshes, twin, tmp_path / "missing.obj"]  # each file once, a missing one stays
    assert batch._unique_names(got) == [*NAMES, "char0-2", "missing"]
    with pytest.raises(rigjax.RigError, match="no mesh file matches"):
        batch.expand_meshes([str(tmp_path / "*.ply")])
    assert not batch.is_batch([meshes[0]]) and not batch.is_batch([tmp_path / "missing.obj"])
    assert batch.is_batch([folder]) and batch.is_batch([str(folder / "*.obj")]) and batch.is_batch(meshes)


def test_local_cluster_matches_one_by_one(meshes, one_by_one, tmp_path):
    rows = batch.rig_many(meshes, tmp_path / "out", scheduler="local:2", skeleton="human", progress=False)
    assert [r["status"] for r in rows] == ["ok"] * 3, rows
    _assert_same_rigs(one_by_one, tmp_path / "out", NAMES)
    summary = _summary(tmp_path / "out")
    assert set(summary) == set(NAMES) and all(r["skeleton"] == "human" for r in summary.values())


def test_pool_matches_in_process_and_skips_a_bad_file(meshes, one_by_one, bad_file, tmp_path, capsys):
    outs = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        rc = main(["rig", *map(str, meshes), str(bad_file), "--out", str(out), "--skeleton", "human",
                   "--jobs", jobs, "-q"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 1
        assert err[-1].startswith("rigjax rig: error: 1 of 4 failed: broken"), err[-1]
        assert any("error    broken:" in ln and "no vertices" in ln for ln in err), err
        summary = _summary(out)
        assert summary["broken"]["status"] == "error" and "no vertices" in summary["broken"]["error"]
        assert all(summary[n]["status"] == "ok" for n in NAMES)
        assert not (out / "broken").exists()
        outs[jobs] = out
    _assert_same_rigs(outs["1"], outs["2"], NAMES)
    _assert_same_rigs(one_by_one, outs["1"], NAMES)


def dies_on_char1(task):
    """A task whose worker is killed while rigging char1, once char0's rig is written."""
    if task.name == "char1":
        done = Path(task.out).parent / "char0" / "report.json"
        t0 = time.monotonic()
        while not done.exists() and time.monotonic() - t0 < 120:
            time.sleep(0.1)
        time.sleep(1.0)  # char0's row reaches the main process first
        os.kill(os.getpid(), signal.SIGKILL)
    return batch.rig_task(task)


def test_killed_worker_loses_nothing_and_rerun_completes(meshes, one_by_one, tmp_path):
    out = tmp_path / "out"
    rows = batch.rig_many(meshes[:2], out, jobs=2, skeleton="human", progress=False, task=dies_on_char1)
    assert rows[0]["status"] == "ok"
    assert rows[1]["status"] == "error" and rows[1]["error"] == batch.WORKER_DIED  # also killed alone
    summary = _summary(out)
    assert summary["char1"]["status"] == "error" and summary["char0"]["status"] == "ok"
    assert (out / "char0" / "report.json").is_file() and not (out / "char1" / "report.json").exists()
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "char0").iterdir()}

    rows = batch.rig_many(meshes[:2], out, jobs=2, skeleton="human", progress=False)
    assert [r["status"] for r in rows] == ["ok", "ok"] and [r["skipped"] for r in rows] == [True, False]
    assert {p.name: p.stat().st_mtime_ns for p in (out / "char0").iterdir()} == stamps  # untouched
    _assert_same_rigs(one_by_one, out, NAMES[:2])
    assert all(r["status"] == "ok" for r in _summary(out).values())

    # Other settings, or another input, are not done; the same bytes under a new mtime are.
    settings = json.loads((out / "char0" / "report.json").read_text())["batch"]["settings"]
    task = batch.RigTask(mesh=str(meshes[0]), out=str(out / "char0"), name="char0", settings=settings)
    assert batch.finished_row(task)["skipped"]
    assert batch.finished_row(dataclasses.replace(task, settings="other")) is None
    (tmp_path / "copy").mkdir()
    copy = tmp_path / "copy" / "char0.obj"
    copy.write_bytes(meshes[0].read_bytes())
    os.utime(copy, ns=(1, 1))
    assert batch.finished_row(dataclasses.replace(task, mesh=str(copy))) is not None
    copy.write_bytes(meshes[0].read_bytes().replace(b"v ", b"v  ", 1))  # one byte more
    assert batch.finished_row(dataclasses.replace(task, mesh=str(copy))) is None
    opts = rigjax.default_options()
    assert batch._settings_key("human", opts, {"beam_width": 0}) != batch._settings_key("human", opts, {})
