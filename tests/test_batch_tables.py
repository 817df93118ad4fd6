"""The batch runner's gathered tables (Parquet, JSON lines), task order by cost, worker environment."""

import json
import os

import numpy as np
import pytest

from rigjax import batch
from rigjax import evaluate as ev
from rigjax.errors import RigError

ROWS = [
    {"name": "a", "status": "ok", "error": None, "reasons": [], "seconds": 1.5, "skipped": False,
     "skin": {"precision": 0.9, "n": 20}, "mixed": "text"},
    {"name": "b", "status": "error", "error": "no vertices", "reasons": ["x", "y"], "seconds": None,
     "skipped": True, "skin": {"precision": 0.5, "n": 3}, "mixed": 3.0},
    {"name": "c", "status": "doubtful", "reasons": ["z"], "seconds": float("nan"), "extra": np.float32(2.0)},
]
# What every format must give back: missing keys and non-finite floats as nulls, numpy scalars as numbers.
EXPECTED = [
    {"name": "a", "status": "ok", "error": None, "reasons": [], "seconds": 1.5, "skipped": False,
     "skin": {"precision": 0.9, "n": 20}, "mixed": "text", "extra": None},
    {"name": "b", "status": "error", "error": "no vertices", "reasons": ["x", "y"], "seconds": None,
     "skipped": True, "skin": {"precision": 0.5, "n": 3}, "mixed": 3.0, "extra": None},
    {"name": "c", "status": "doubtful", "error": None, "reasons": ["z"], "seconds": None, "skipped": None,
     "skin": None, "mixed": None, "extra": 2.0},
]


def _dense(rows):
    keys = list(EXPECTED[0])
    return [{k: r.get(k) for k in keys} for r in rows]


def test_parquet_table_round_trip(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")  # the optional parquet extra, not rigjax
    path = batch.write_table(ROWS, tmp_path / "rows.parquet")
    table = pq.read_table(path)
    assert table.column_names == list(EXPECTED[0])
    got = table.to_pylist()
    # A column of strings and numbers has no common Arrow type: it is stored as JSON text.
    assert [r.pop("mixed") for r in got] == ['"text"', "3.0", None]
    assert got == [{k: v for k, v in r.items() if k != "mixed"} for r in EXPECTED]
    assert table.schema.field("seconds").type == "double" and table.schema.field("skipped").type == "bool"
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically, nothing left behind


@pytest.mark.parametrize("suffix", [".jsonl", ".json"])
def test_json_tables_round_trip(tmp_path, suffix):
    path = batch.write_table(ROWS, tmp_path / f"rows{suffix}")
    text = path.read_text()
    rows = ([json.loads(ln) for ln in text.splitlines()] if suffix == ".jsonl" else json.loads(text))
    assert _dense(rows) == EXPECTED
    empty = batch.write_table([], tmp_path / f"empty{suffix}").read_text()
    assert empty == ("" if suffix == ".jsonl" else "[]\n")


def test_table_errors(tmp_path, monkeypatch):
    with pytest.raises(RigError, match="a table is"):
        batch.write_table(ROWS, tmp_path / "rows.csv")
    monkeypatch.setattr(batch, "parquet_available", lambda: False)
    with pytest.raises(RigError, match="needs pyarrow"):
        batch.write_table(ROWS, tmp_path / "rows.parquet")
    with pytest.raises(RigError, match="needs pyarrow"):  # before any character is rigged
        batch.rig_many([tmp_path / "missing.obj"], tmp_path / "out", parquet=True, jobs=1, progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / "rows.parquet").exists()
    # Without pyarrow the default batch still works: JSON lines and JSON only.
    rows = batch.rig_many([tmp_path / "missing.obj"], tmp_path / "out", jobs=1, progress=False)
    assert rows[0]["status"] == "error" and "no such file" in rows[0]["error"].lower()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["summary.json", "summary.jsonl"]


def test_batch_summary_parquet_matches_json(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    paths = [tmp_path / "missing.obj", tmp_path / "broken.obj"]
    paths[1].write_text("not a mesh\n")
    rows = batch.rig_many(paths, tmp_path / "out", jobs=1, progress=False)
    assert [r["status"] for r in rows] == ["error", "error"]
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert pq.read_table(tmp_path / "out" / "summary.parquet").to_pylist() == doc["characters"]


def _recording_pool(calls):
    def pool_results(fn, queue, workers):
        calls.append(list(queue))
        for k, t in enumerate(queue):
            yield k, fn(t)
    return pool_results


def test_costliest_tasks_start_first_and_indices_map_back(monkeypatch):
    calls = []
    monkeypatch.setattr(batch, "_pool_results", _recording_pool(calls))
    tasks = [3, 10, 1, 10, 7]
    got = dict(batch.run_tasks(str, tasks, jobs=2, cost=lambda t: t))
    assert calls == [[10, 10, 7, 3, 1]]  # ties keep their order
    assert got == {i: str(t) for i, t in enumerate(tasks)}  # each result under its own index
    calls.clear()
    assert list(batch.run_tasks(str, tasks, jobs=1, cost=lambda t: t)) == [(i, str(t)) for i, t in
                                                                           enumerate(tasks)]
    assert calls == []  # in this process: in the given order


def test_eval_table_formats_and_order(monkeypatch, tmp_path, capsys):
    pq = pytest.importorskip("pyarrow.parquet")
    corpus = tmp_path / "corpus" / "rigged"
    sizes = {"small": 10, "big": 1000, "none": 0, "mid": 100}
    for m, n in sizes.items():
        (corpus / m).mkdir(parents=True)
        if n:
            (corpus / m / f"{m}.bind.obj").write_text("v 0 0 0\n" * n)
    monkeypatch.setattr(ev, "splits", lambda: {"dev": {"rigged": list(sizes)}})
    monkeypatch.setattr(ev, "_eval_model", lambda t: {"model": t[0], "status": "ok", "cd_j2j": len(t[0])})
    calls = []
    monkeypatch.setattr(batch, "_pool_results", _recording_pool(calls))
    assert ev.run_eval("dev", out=tmp_path / "rows.parquet", jobs=2, shared=tmp_path) == 0
    assert [t[0] for t in calls[0]] == ["big", "mid", "small", "none"]
    rows = pq.read_table(tmp_path / "rows.parquet").to_pylist()
    assert rows == [{"model": m, "status": "ok", "cd_j2j": len(m)} for m in sizes]  # split order
    assert ev.run_eval("dev", out=tmp_path / "rows.jsonl", jobs=1, shared=tmp_path) == 0
    lines = (tmp_path / "rows.jsonl").read_text().splitlines()
    assert [json.loads(ln) for ln in lines] == rows
    capsys.readouterr()


def test_worker_environment(monkeypatch):
    for k in batch.ONE_THREAD:  # (Dask sets them in its parent process too)
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert batch.worker_environment(1, cores=2) == {}
    env = batch.worker_environment(2, cores=2)
    assert env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"
    assert "OMP_NUM_THREADS" not in env and "XLA_FLAGS" not in env  # the user's choice; XLA's cache key


def worker_env_report(_):
    """A pool task: what its worker's environment says."""
    return os.environ.get("OPENBLAS_NUM_THREADS"), os.environ.get("MKL_NUM_THREADS")


def test_pool_workers_get_the_environment_and_the_parent_keeps_its_own(monkeypatch):
    for k in batch.ONE_THREAD:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "2")
    monkeypatch.setattr(batch, "default_jobs", lambda: 2)
    got = dict(batch.run_tasks(worker_env_report, [0, 1], jobs=2))
    assert got[0] == got[1] == ("1", "2")
    assert "OPENBLAS_NUM_THREADS" not in os.environ and os.environ["MKL_NUM_THREADS"] == "2"
