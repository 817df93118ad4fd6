"""Many characters: rig a list of meshes in a process pool or on a Dask cluster, resumably.

:func:`rig_many` (``rigjax rig A.obj B.obj ... --out DIR``) writes ``DIR/<mesh stem>/`` per mesh
(``Rig.save``: ``report.json`` last, so a folder with one is complete) and ``DIR/summary.jsonl``
(one JSON line per character, appended as each finishes) and ``DIR/summary.json`` (every row, one
line each, rewritten as they finish), and at the end the gathered table ``DIR/summary.parquet``
when pyarrow is installed (the ``parquet`` extra; :func:`write_table`). A failed character is a
row, never the end of the batch.

Where the work runs (:func:`run_tasks`, shared with ``rigjax eval``):

- ``jobs=1`` (or one task): in this process, one after another.
- ``jobs=N``: a pool of N *spawned* processes (JAX is not fork-safe, and workers must not share
  JAX state); each turns on the persistent compilation cache, so they share compilations. When
  the workers are as many as the cores, their BLAS libraries run on one thread each
  (:func:`worker_environment`). A task
  whose worker dies (a crash, the out-of-memory killer) is retried once in a process of its own;
  if that dies too, its row says so and the batch goes on.
- ``scheduler="tcp://host:8786"`` (or a ``distributed.Client``): a Dask cluster; ``"local:N"`` starts a
  ``LocalCluster`` of N single-threaded worker processes, the same code path. Paths must be visible to
  the workers (a shared file system): the workers read the meshes and write the folders.

Resume: a character is skipped when its folder holds a ``report.json`` whose ``batch`` record names
the same settings (skeleton, options, rotation, hints, beam) and the same input file: the same size
and modification time, or else the same SHA-256 of its bytes (a copied or touched file that did not
change is still done).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from . import pipeline
from ._cache import enable_compilation_cache
from ._output import check_output_folder, expand_meshes, is_batch
from .errors import RigError
from .params import Options, as_dict
from .skeleton import Skeleton, load_skeleton

__all__ = [
    "RigTask", "rig_many", "rig_task", "run_tasks", "expand_meshes", "is_batch", "default_jobs",
    "finished_row", "write_table", "worker_environment", "parquet_available", "TABLE_SUFFIXES",
]

#: What a worker that died says (the row's ``error``).
WORKER_DIED = "the worker process died (a crash, or killed: out of memory?), also when retried alone"


def default_jobs() -> int:
    """The cores this process may use (``os.process_cpu_count``, the affinity mask where known)."""
    count = getattr(os, "process_cpu_count", None)
    if count is not None:
        return max(1, count() or 1)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


# ------------------------------------------------------------------------------------- inputs


def _unique_names(paths: Sequence[Path]) -> list[str]:
    """The folder name of each mesh: its stem, then ``stem-2``, ``stem-3`` ... when stems collide."""
    names, taken = [], set()
    for p in paths:
        stem = p.stem or "mesh"
        name, k = stem, 1
        while name.lower() in taken:
            k += 1
            name = f"{stem}-{k}"
        taken.add(name.lower())
        names.append(name)
    return names


# ------------------------------------------------------------------------------------- one task


@dataclass(frozen=True)
class RigTask:
    """One character of a batch (picklable: it travels to a worker).

    mesh : the mesh file. out : its rig folder. name : the folder's name (the summary's key).
    skeleton, options, rig_kwargs : as :func:`rigjax.rig` (``config=options``). settings : the
    fingerprint of all of these, stored in ``report.json`` (``batch.settings``) for resuming.
    """

    mesh: str
    out: str
    name: str
    skeleton: Any = "auto"
    options: Options | None = None
    rig_kwargs: dict[str, Any] = field(default_factory=dict)
    settings: str = ""


def _row(task: RigTask, **values) -> dict[str, Any]:
    row = {"name": task.name, "source": task.mesh, "out": task.out, "status": "error", "error": None,
           "skeleton": None, "reasons": [], "seconds": None, "skipped": False}
    row.update(values)
    return row


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _stamp(path: str) -> dict[str, Any] | None:
    """What identifies the input file: absolute path, size, mtime (ns), SHA-256; None if unreadable."""
    try:
        st = os.stat(path)
        return {"source": os.path.abspath(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                "sha256": _sha256(path)}
    except OSError:
        return None


def rig_task(task: RigTask) -> dict[str, Any]:
    """Rig one mesh, write its folder (``Rig.save``, atomic) and return its summary row:
    ``name, source, out, status (ok | doubtful | error), error, skeleton, reasons, seconds, skipped``.
    Never raises for a bad character: the row carries the one-line error."""
    t0 = time.perf_counter()
    try:
        stamp = _stamp(task.mesh)  # before rigging: a file changed meanwhile is rigged again next time
        r = pipeline.rig(task.mesh, task.skeleton, config=task.options, **task.rig_kwargs)
        r.report["batch"] = {**(stamp or {}), "settings": task.settings}
        r.save(task.out)
        v = r.report.get("verdict", {})
        return _row(task, status=v.get("status", "ok"), skeleton=r.skeleton.name,
                    reasons=list(v.get("reasons", [])), seconds=round(time.perf_counter() - t0, 3))
    except RigError as e:
        message = str(e)
    except MemoryError:
        message = "out of memory"
    except Exception as e:  # a bug, not bad input: still one row
        message = f"internal error: {type(e).__name__}: {e}"
    return _row(task, error=message, seconds=round(time.perf_counter() - t0, 3))


def finished_row(task: RigTask) -> dict[str, Any] | None:
    """The row of a character already rigged with the same settings from the same input (see the
    module docstring), read from its ``report.json``; None when it must be rigged."""
    try:
        rep = json.loads((Path(task.out) / "report.json").read_text())
        b = rep["batch"]
        if b["settings"] != task.settings:
            return None
        st = os.stat(task.mesh)
        same = (b["size"], b["mtime_ns"]) == (st.st_size, st.st_mtime_ns)
        if not same and not (b["size"] == st.st_size and b["sha256"] == _sha256(task.mesh)):
            return None
        v = rep.get("verdict") or {}
        return _row(task, status=v.get("status", "ok"), skeleton=rep.get("skeleton"),
                    reasons=list(v.get("reasons") or []), skipped=True,
                    seconds=round(float((rep.get("timings") or {}).get("total") or 0.0), 3))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _settings_key(skeleton, options: Options, rig_kwargs: dict) -> str:
    spec = skeleton.name if isinstance(skeleton, Skeleton) else str(skeleton)
    opts = {k: v for k, v in as_dict(options).items() if k != "source"}  # contents, not where from
    text = json.dumps(pipeline._jsonable({"skeleton": spec, "options": opts, "rig": rig_kwargs}),
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


# ------------------------------------------------------------------------------------- runner


@dataclass(frozen=True)
class _Failure:
    """A task that raised (or whose worker died) instead of returning its result."""

    message: str


_WORKER: dict[str, Any] = {"ready": False, "started": None}

#: The thread counts of the BLAS / OpenMP libraries in a worker that has no core to spare.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_environment(workers: int, cores: int | None = None) -> dict[str, str]:
    """The environment of each of ``workers`` processes on a machine of ``cores`` (default
    :func:`default_jobs`): when they are at least as many as the cores, the BLAS / OpenMP
    libraries on one thread each (:data:`ONE_THREAD`, as Dask's nanny has it), else ``{}``; a
    variable the user set is kept.

    XLA keeps its threads: ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` gained nothing
    measurable with 2 workers on 2 cores (benchmarks/bench_batch.py), and XLA's flags are part of
    its compilation cache key, so such workers would compile everything again (about 45 CPU
    seconds each on the first batch) instead of loading what single runs cached."""
    cores = default_jobs() if cores is None else cores
    if workers < cores:
        return {}
    return {k: v for k, v in ONE_THREAD.items() if k not in os.environ}


def _worker_setup(started=None) -> None:
    """Once per worker process: the persistent compilation cache (workers share compilations);
    ``started`` is the pool's queue of (task index, pid) sent as each task begins."""
    _WORKER["started"] = started
    if not _WORKER["ready"]:
        enable_compilation_cache()
        _WORKER["ready"] = True


def _call(fn: Callable, task) -> Any:
    try:
        return fn(task)
    except Exception as e:
        return _Failure(f"{type(e).__name__}: {e}")


def _run_in_worker(fn: Callable, index: int, task) -> Any:
    _worker_setup(_WORKER["started"])
    if _WORKER["started"] is not None:
        _WORKER["started"].put((index, os.getpid()))  # SimpleQueue: written before the task runs
    return _call(fn, task)


def run_tasks(
    fn: Callable[[Any], Any], tasks: Sequence[Any], *, jobs: int | None = None, scheduler=None,
    on_error: Callable[[Any, str], Any] | None = None, cost: Callable[[Any], float] | None = None,
) -> Iterator[tuple[int, Any]]:
    """Run ``fn(task)`` for every task; yield ``(index, result)`` as each finishes.

    Parameters
    ----------
    fn : a top-level (picklable) function. tasks : picklable arguments, started in this order.
    jobs : worker processes (default :func:`default_jobs`); 1 (or one task) runs here, in order.
    scheduler : a Dask scheduler address, ``"local"`` / ``"local:N"`` (a LocalCluster of N
        single-threaded processes), or a ``distributed.Client``; overrides ``jobs``.
    on_error : ``(task, message) -> result`` for a task that raised or whose worker died
        (default: the :class:`_Failure` itself).
    cost : ``task -> estimated work`` (e.g. the mesh file's size): workers start the costliest
        first, so that they finish together (the yielded indices still refer to ``tasks``).
    """
    def result(i, res):
        if isinstance(res, _Failure) and on_error is not None:
            return on_error(tasks[i], res.message)
        return res

    if not tasks:
        return
    n = min(default_jobs() if jobs is None else int(jobs), len(tasks))
    order = list(range(len(tasks)))
    if cost is not None and (scheduler is not None or n > 1):
        order.sort(key=lambda i: -cost(tasks[i]))  # stable: ties keep their order
    queue = [tasks[i] for i in order]
    if scheduler is not None:
        it = _dask_results(fn, queue, scheduler)
    else:
        it = ((i, _call(fn, t)) for i, t in enumerate(queue)) if n <= 1 else _pool_results(fn, queue, n)
    for k, res in it:
        yield order[k], result(order[k], res)


def _pool(workers: int, started):
    ctx = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_setup, initargs=(started,))


@contextmanager
def _environ(env: dict[str, str]):
    """``os.environ`` updated while worker processes are spawned (they inherit it; the BLAS
    libraries read theirs when numpy loads, before any initializer could set it), then restored."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _pool_results(fn, tasks, workers: int) -> Iterator[tuple[int, Any]]:
    ctx = multiprocessing.get_context("spawn")
    env = worker_environment(workers)
    todo, alone, dry = list(range(len(tasks))), [], 0
    while todo:
        started = ctx.SimpleQueue()
        with _environ(env):  # the pool spawns its processes on demand, as tasks are submitted
            ex = _pool(min(workers, len(todo)), started)
            futures = {ex.submit(_run_in_worker, fn, i, tasks[i]): i for i in todo}
        done = set()
        try:
            for f in as_completed(futures):
                try:
                    res = f.result()
                except BrokenProcessPool:  # a worker died: the executor stops them all
                    continue  # still collect those that finished
                done.add(futures[f])
                yield futures[f], res
        finally:
            ex.shutdown(wait=False, cancel_futures=True)
        left = [i for i in todo if i not in done]
        begun = set()
        while not started.empty():
            begun.add(started.get()[0])
        # Those that had begun may have killed it: each runs again alone. The others start over.
        suspects = [i for i in left if i in begun]
        alone += suspects
        todo = [i for i in left if i not in begun]
        dry = 0 if suspects or len(done) else dry + 1
        if todo and dry >= 2:  # workers die before any task begins
            for i in todo:
                yield i, _Failure("the worker processes die at start")
            todo = []
    for i in alone:
        started = ctx.SimpleQueue()
        with _environ(env):
            ex = _pool(1, started)
            future = ex.submit(_run_in_worker, fn, i, tasks[i])
        try:
            res = future.result()
        except BrokenProcessPool:
            res = _Failure(WORKER_DIED)
        finally:
            ex.shutdown(wait=False, cancel_futures=True)
        yield i, res


def _dask_results(fn, tasks, scheduler) -> Iterator[tuple[int, Any]]:
    try:
        import distributed  # optional: the ``cluster`` extra
    except ImportError:
        raise RigError("a Dask scheduler needs the cluster extra: pip install 'rigjax[cluster]'") from None
    cluster, client = None, None
    if isinstance(scheduler, distributed.Client):
        client_given = scheduler
    else:
        client_given = None
        text = str(scheduler)
        if text == "local" or text.startswith("local:"):
            n_text = text.partition(":")[2] or str(default_jobs())
            if not n_text.isdigit() or int(n_text) < 1:
                raise RigError(f"scheduler {text!r}: expected local:N with N >= 1 workers")
            cluster = distributed.LocalCluster(
                n_workers=int(n_text), threads_per_worker=1, processes=True, dashboard_address=None,
                env=worker_environment(int(n_text)),
            )
            client = distributed.Client(cluster)
        else:
            try:
                client = distributed.Client(text, timeout="20s")
            except (OSError, TimeoutError, ValueError) as e:
                raise RigError(f"{text}: cannot reach the Dask scheduler ({e})") from None
    c = client_given or client
    try:
        futures = [c.submit(_run_in_worker, fn, i, t, pure=False) for i, t in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        for f in distributed.as_completed(futures):
            try:
                res = f.result()
            except distributed.KilledWorker:
                res = _Failure(WORKER_DIED)
            except Exception as e:
                res = _Failure(f"{type(e).__name__}: {e}")
            yield index[f.key], res
            f.release()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------------- tables

#: The gathered table's formats, by the file's suffix (:func:`write_table`).
TABLE_SUFFIXES = (".parquet", ".jsonl", ".json")


def parquet_available() -> bool:
    """Whether :func:`write_table` can write Parquet (pyarrow is installed: the ``parquet`` extra)."""
    return importlib.util.find_spec("pyarrow") is not None


def _arrow_table(rows: Sequence[dict]):
    """rows -> a pyarrow Table: one column per key (in order of first appearance; a row without
    it is null there); a column whose values have no common Arrow type is stored as JSON text."""
    import pyarrow as pa  # optional (the parquet extra), and heavy: only when a table is written

    names = list(dict.fromkeys(k for r in rows for k in r))
    columns = {}
    for k in names:
        values = [r.get(k) for r in rows]
        try:
            columns[k] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            columns[k] = pa.array([None if v is None else json.dumps(v) for v in values], type=pa.string())
    return pa.table(columns)


def write_table(rows: Sequence[dict], path: str | os.PathLike, *, kind: str | None = None) -> Path:
    """Write ``rows`` (dicts of JSON-like values) as one table, in the format ``kind`` (default
    ``path``'s suffix): ``.parquet`` (needs pyarrow, the ``parquet`` extra), ``.jsonl`` (one JSON
    object a line) or ``.json`` (a list, one row a line). Non-finite floats become nulls. Written
    atomically (a temporary file renamed). Returns the path."""
    path = Path(path)
    suffix = (kind or path.suffix).lower()
    if suffix not in TABLE_SUFFIXES:
        raise RigError(f"{path}: a table is {', '.join(TABLE_SUFFIXES)}, not {suffix or 'no suffix'!r}")
    clean = [pipeline._jsonable(r) for r in rows]
    tmp = path.with_name(f".{path.name}.tmp")
    if suffix == ".parquet":
        if not parquet_available():
            raise RigError(f"{path}: writing Parquet needs pyarrow: pip install 'rigjax[parquet]' "
                           "(or write .jsonl)")
        import pyarrow.parquet as pq  # optional, see _arrow_table

        pq.write_table(_arrow_table(clean), tmp)
    elif suffix == ".jsonl":
        tmp.write_text("".join(json.dumps(r) + "\n" for r in clean))
    else:
        tmp.write_text("[\n" + ",\n".join(json.dumps(r) for r in clean) + "\n]\n" if clean else "[]\n")
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------------------------- summary


_RESUME = ("a character is skipped when its folder holds report.json with the same batch.settings "
           "and the same input (size and mtime, or SHA-256)")


class _Summary:
    """``summary.jsonl`` appended per row, ``summary.json`` (one row a line) rewritten atomically
    (at most every ``every`` seconds while running, and at the end); ``parquet``: also
    ``summary.parquet`` (every row) at the end."""

    def __init__(self, out: Path, n: int, every: float = 1.0, parquet: bool = False):
        self.out, self.n, self.every, self.parquet = out, n, every, parquet
        self.rows: dict[int, dict] = {}
        self.last = 0.0
        self.lines = open(out / "summary.jsonl", "w")  # this run's rows

    def add(self, i: int, row: dict) -> None:
        self.rows[i] = row
        self.lines.write(json.dumps(pipeline._jsonable(row)) + "\n")
        self.lines.flush()
        if time.monotonic() - self.last >= self.every:
            self.write()

    def write(self) -> None:
        rows = [self.rows[i] for i in sorted(self.rows)]
        counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "doubtful", "error")}
        head = {"total": self.n, **counts, "pending": self.n - len(rows),
                "skipped": sum(bool(r.get("skipped")) for r in rows), "resume": _RESUME}
        body = ",\n".join("  " + json.dumps(pipeline._jsonable(r)) for r in rows)
        text = json.dumps(head, indent=1)[:-2] + ',\n "characters": [\n' + body + "\n ]\n}\n"
        tmp = self.out / ".summary.json.tmp"
        tmp.write_text(text)
        os.replace(tmp, self.out / "summary.json")
        self.last = time.monotonic()

    def close(self) -> None:
        self.write()
        self.lines.close()
        if self.parquet:
            write_table([self.rows[i] for i in sorted(self.rows)], self.out / "summary.parquet")


def _line(row: dict) -> str:
    """The progress output's row for one character."""
    if row["status"] == "error":
        return f"error    {row['name']}: {row['error']}"
    secs = f"{row['seconds']:.1f} s" if isinstance(row.get("seconds"), int | float) else ""
    text = f"{row['status']:<8s} {row['name']}  {row['skeleton']}  {secs}"
    if row["status"] == "doubtful":
        text += f"  ({'; '.join(row['reasons'])})"
    return text


# ------------------------------------------------------------------------------------- the batch


def rig_many(
    paths,
    out: str | os.PathLike,
    *,
    jobs: int | None = None,
    scheduler=None,
    skeleton: str | os.PathLike | Skeleton = "auto",
    config: str | os.PathLike | Options | None = None,
    hints: dict | None = None,
    beam_width: int | None = None,
    rotate=None,
    up: str | None = None,
    forward: str | None = None,
    resume: bool = True,
    parquet: bool | None = None,
    progress: bool = True,
    verbose: bool = True,
    task: Callable[[RigTask], dict] = rig_task,
) -> list[dict[str, Any]]:
    """Rig many meshes into ``out/<mesh stem>/`` (see the module docstring).

    Parameters
    ----------
    paths : a mesh file, folder or glob pattern, or a list of them (:func:`expand_meshes`).
    out : the batch folder: ``out/<name>/`` per character (stems made unique: ``man``, ``man-2``),
        ``out/summary.json`` and ``out/summary.jsonl``.
    jobs, scheduler : where the work runs (:func:`run_tasks`): default a pool of
        :func:`default_jobs` spawned processes; ``jobs=1`` in this process.
    skeleton, config, hints, beam_width, rotate, up, forward : as :func:`rigjax.rig`, for every mesh.
    resume : skip characters already rigged with these settings from the same input (default).
    parquet : also gather the rows into ``out/summary.parquet`` at the end: None (default) when
        pyarrow is installed, True always (a RigError before anything runs if it is not).
    progress : a tqdm bar on stderr, with a row per finished character (``verbose``: also the
        ones that are ok; otherwise only errors and doubtful rigs).
    task : the function that rigs one :class:`RigTask` (top-level, picklable; default
        :func:`rig_task`), e.g. one that wraps it.

    Returns
    -------
    list of row dicts in input order (see :func:`rig_task`); ``skipped`` marks resumed ones.
    """
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    meshes = expand_meshes(items)
    if not meshes:
        raise RigError("no meshes to rig")
    out = check_output_folder(out)
    # The settings are checked once, here, before any worker starts.
    opts = pipeline.resolve_options(config)
    kwargs = {"hints": pipeline._check_hints(hints), "beam_width": pipeline._check_beam_width(beam_width)}
    R = pipeline._frame(rotate, up, forward)
    kwargs["rotate"] = None if R is None else R.tolist()
    if not (isinstance(skeleton, str) and skeleton == "auto"):
        load_skeleton(skeleton, params=opts.skeleton)
    settings = _settings_key(skeleton, opts, kwargs)
    if parquet and not parquet_available():
        raise RigError("parquet=True needs pyarrow: pip install 'rigjax[parquet]'")
    parquet = parquet_available() if parquet is None else bool(parquet)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RigError(f"{out}: cannot create the output folder ({e.strerror})") from None
    tasks = [
        RigTask(mesh=str(p), out=str(out / name), name=name, skeleton=skeleton, options=opts,
                rig_kwargs=kwargs, settings=settings)
        for p, name in zip(meshes, _unique_names(meshes))
    ]
    summary = _Summary(out, len(tasks), parquet=parquet)
    rows: list[dict | None] = [None] * len(tasks)
    for i, t in enumerate(tasks):
        row = finished_row(t) if resume else None
        if row is not None:
            rows[i] = row
            summary.add(i, row)
    todo = [i for i, r in enumerate(rows) if r is None]
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="rig", unit="mesh",
               file=sys.stderr, disable=not progress, dynamic_ncols=True)
    try:
        results = run_tasks(task, [tasks[i] for i in todo], jobs=jobs, scheduler=scheduler,
                            on_error=lambda t, message: _row(t, error=message),
                            cost=lambda t: _size(t.mesh))  # largest first: the workers end together
        for k, row in results:
            i = todo[k]
            rows[i] = row
            summary.add(i, row)
            if progress and (verbose or row["status"] != "ok"):
                bar.write(_line(row), file=sys.stderr)
            bar.update(1)
    finally:
        bar.close()
        summary.close()
    return rows  # type: ignore[return-value]


def _size(path: str) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0

