"""The ``rigjax rig`` command as a user feels it, against the original's logged times (issue 13).

Per model: the cold command's wall clock (a fresh ``rigjax rig MESH --out DIR`` process, the
persistent compilation cache warm: one unmeasured run per model fills a fresh cache folder first),
the child's peak RSS, the warm in-process time (one process that first rigs a dev mesh, then each
model once: ``rigjax.rig`` + ``save``, and counts the XLA compilations each model triggers), and
the original's process wall (``total + 0.15 s``, ``../shared/reference/pinocchio/timings-*.txt``),
with ratios and medians. ``--given`` passes the original's template and frame (``--skeleton human
--up +y --forward +z``); without it the defaults run (skeleton auto, orientation search), which
the original does not do.

    .venv/bin/python benchmarks/bench_command.py --given [--models Model9,...] [--repeat 2]
    .venv/bin/python benchmarks/bench_command.py            # defaults: skeleton auto, orientation search
    .venv/bin/python benchmarks/bench_command.py --given --stages --models Model1   # RSS stage by stage

``--stages``: instead, one cold command per model (``rigjax.cli.main`` in a fresh process, cache
warm) with the resident memory after each stage and each stage's own peak (Linux: ``VmHWM``
reset through ``/proc/self/clear_refs`` at every mark).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CORPUS = SHARED / "corpus" / "cosmic_blobs"
TIMINGS = SHARED / "reference" / "pinocchio" / "timings-2026-12-15.txt"
MODELS = [f"Model{i}" for i in range(9, 17)]
WARMUP = "Model1"  # a dev mesh: the warm process has seen one mesh of the class before
GIVEN = ["--skeleton", "human", "--up", "+y", "--forward", "+z"]


def original_walls() -> dict[str, float]:
    """{model: the original's process wall (s)} = logged ``total`` + 0.15 s (the log's own note)."""
    out = {}
    for line in TIMINGS.read_text().splitlines():
        m = re.match(r"(\S+) TIMING .*total=([0-9.]+)", line)
        if m:
            out[m.group(1)] = float(m.group(2)) + 0.15
    return out


def command(mesh: Path, out: Path, given: bool) -> list[str]:
    return [str(Path(sys.executable).with_name("rigjax")), "rig", str(mesh), "--out", str(out), "--quiet",
            *(GIVEN if given else [])]


def cold_runs(models: list[str], given: bool, repeat: int, cache: Path, tmp: Path) -> dict[str, dict]:
    """{model: {"walls": [s], "rss_mib": [MiB]}} of fresh command processes (cache warm), each under
    ``/usr/bin/time -v`` for its own peak RSS (``RUSAGE_CHILDREN``'s is the largest child so far)."""
    env = dict(os.environ, RIGJAX_CACHE_DIR=str(cache))
    env.pop("RIGJAX_NO_CACHE", None)
    rows: dict[str, dict] = {m: {"walls": [], "rss_mib": []} for m in models}
    for k in range(repeat + 1):  # pass 0 fills the cache, unmeasured
        for m in models:
            cmd = ["/usr/bin/time", "-v", *command(CORPUS / f"{m}.obj", tmp / f"cold-{m}-{k}", given)]
            t = time.perf_counter()
            r = subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
            wall = time.perf_counter() - t
            kb = re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr)
            rss = int(kb.group(1)) / 1024 if kb else float("nan")
            if k:
                rows[m]["walls"].append(wall)
                rows[m]["rss_mib"].append(rss)
            print(f"  cold {m} pass {k}: {wall:6.2f} s, {rss:4.0f} MiB (load {os.getloadavg()[0]:.1f})",
                  file=sys.stderr, flush=True)
    return rows


WARM_SCRIPT = r"""
import json, sys, time
from jax import monitoring
import rigjax
compiles = [0]
def on_duration(event, duration, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
        compiles[0] += 1
monitoring.register_event_duration_secs_listener(on_duration)
rigjax.enable_compilation_cache()
models, given, corpus, tmp = json.loads(sys.argv[1])
kw = dict(skeleton="human", up="+y", forward="+z") if given else {}
rows = {}
for m in models:
    c0, t = compiles[0], time.perf_counter()
    r = rigjax.rig(f"{corpus}/{m}.obj", verbose=False, **kw)
    r.save(f"{tmp}/warm-{m}")
    rows[m] = {"s": time.perf_counter() - t, "compiles": compiles[0] - c0, "skeleton": r.skeleton.name}
print(json.dumps(rows))
"""


STAGES_SCRIPT = r"""
import json, sys, time
def status():
    d = {}
    for line in open("/proc/self/status"):
        k, _, v = line.partition(":")
        if k in ("VmHWM", "VmRSS", "RssAnon", "RssFile"):
            d[k] = int(v.split()[0]) / 1024
    return d
rows = []
def mark(name):
    d = status()
    rows.append([name, d["VmHWM"], d["VmRSS"], d["RssAnon"], d["RssFile"]])
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM: the next row's peak is its own stage's
mark("python")
import numpy
mark("import numpy")
import jax
mark("import jax")
from rigjax import cli, pipeline
mark("import rigjax.pipeline")
run, save = pipeline._Stages.run, pipeline.Rig.save
def staged(self, name, fn, *a, **k):
    out = run(self, name, fn, *a, **k)
    mark(name)
    return out
def saved(self, out):
    mark("rig() rest")
    r = save(self, out)
    mark("save")
    return r
pipeline._Stages.run, pipeline.Rig.save = staged, saved
code = cli.main(json.loads(sys.argv[1]))
mark("exit")
print(json.dumps({"code": code, "rows": rows}))
"""


def stage_runs(models: list[str], given: bool, cache: Path, tmp: Path) -> None:
    """Print, per model, one cold command's RSS after each stage and each stage's own peak (MiB)."""
    env = dict(os.environ, RIGJAX_CACHE_DIR=str(cache))
    env.pop("RIGJAX_NO_CACHE", None)
    for k, m in enumerate([models[0], *models]):  # the first fills the cache, unmeasured
        argv = command(CORPUS / f"{m}.obj", tmp / f"stages-{m}-{k}", given)[1:]
        r = subprocess.run([sys.executable, "-c", STAGES_SCRIPT, json.dumps(argv)], env=env, check=True,
                           capture_output=True, text=True)
        if not k:
            continue
        rows = json.loads(r.stdout.strip().splitlines()[-1])["rows"]
        print(f"{m}: {'stage':22s} {'peak':>6s} {'after':>6s} {'anon':>6s} {'file':>6s}  (MiB)")
        for name, hwm, rss, anon, file in rows:
            print(f"{'':{len(m) + 1}s} {name:22s} {hwm:6.0f} {rss:6.0f} {anon:6.0f} {file:6.0f}")
        print(f"{'':{len(m) + 1}s} {'peak':22s} {max(r[1] for r in rows):6.0f}")


def warm_runs(models: list[str], given: bool, cache: Path, tmp: Path) -> dict[str, dict]:
    """{model: {"s", "compiles", "skeleton"}} in one process that rigged ``WARMUP`` first."""
    env = dict(os.environ, RIGJAX_CACHE_DIR=str(cache))
    arg = json.dumps([[WARMUP, *models], given, str(CORPUS), str(tmp)])
    r = subprocess.run([sys.executable, "-c", WARM_SCRIPT, arg], env=env, check=True,
                       capture_output=True, text=True)
    rows = json.loads(r.stdout.strip().splitlines()[-1])
    rows.pop(WARMUP)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--given", action="store_true", help="the original's template and frame (human, +y, +z)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--repeat", type=int, default=2, help="measured cold runs per model")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    ap.add_argument("--stages", action="store_true", help="only: RSS stage by stage, one cold run per model")
    a = ap.parse_args()
    models = a.models.split(",")
    if a.stages:
        with tempfile.TemporaryDirectory(prefix="bench_command-") as d:
            stage_runs(models, a.given, Path(d) / "jax-cache", Path(d))
        return
    orig = original_walls()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_command-") as d:
        tmp = Path(d)
        cache = tmp / "jax-cache"  # fresh per measurement set
        cold = cold_runs(models, a.given, a.repeat, cache, tmp)
        warm = warm_runs(models, a.given, cache, tmp)
    load1 = os.getloadavg()
    mode = ("GIVEN template and frame (human, +y, +z)" if a.given
            else "DEFAULTS (skeleton auto, orientation search)")
    print(f"rigjax rig, {mode}; load average {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'model':8s} {'orig s':>7s} {'cold s':>7s} {'x orig':>6s} {'RSS MiB':>8s} {'warm s':>7s} "
          f"{'x orig':>6s} {'compiles':>8s} skeleton")
    ratios_c, ratios_w, rows, rss = [], [], {}, {}
    for m in models:
        c = statistics.median(cold[m]["walls"])
        w = warm[m]["s"]
        o = orig.get(m, float("nan"))
        ratios_c.append(c / o)
        ratios_w.append(w / o)
        rss[m] = max(cold[m]["rss_mib"])
        rows[m] = {"original_s": o, "cold_s": cold[m]["walls"], "rss_mib": cold[m]["rss_mib"], **warm[m]}
        print(f"{m:8s} {o:7.2f} {c:7.2f} {c / o:6.2f} {rss[m]:8.0f} {w:7.2f} {w / o:6.2f} "
              f"{warm[m]['compiles']:8d} {warm[m]['skeleton']}")
    print(f"{'median':8s} {'':7s} {'':7s} {statistics.median(ratios_c):6.2f} "
          f"{statistics.median(rss.values()):8.0f} {'':7s} {statistics.median(ratios_w):6.2f} "
          f"(warm max {max(ratios_w):.2f} x)")
    if a.json:
        a.json.write_text(json.dumps({"mode": mode, "load": [load0, load1], "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
