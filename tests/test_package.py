"""The package as a user installs and imports it: packaged configs, no JAX side effects, a cheap CLI."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import rigjax
from rigjax import procedural

ROOT = Path(__file__).resolve().parent.parent


def _python(code: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    full = {**os.environ, "RIGJAX_NO_CACHE": "1", **(env or {})}
    full.pop("JAX_ENABLE_X64", None)
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, env=full, capture_output=True, text=True, timeout=600
    )


def test_import_leaves_jax_config_alone(tmp_path):
    code = (
        "import jax\n"
        "a = (jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir)\n"
        "import rigjax\n"
        "rigjax.rig, rigjax.Mesh, rigjax.default_options()\n"
        "import rigjax.pipeline, rigjax.refine, rigjax.search, rigjax.learn, rigjax.evaluate\n"
        "b = (jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir)\n"
        "assert a == b, (a, b)\n"
        "print('same')\n"
    )
    r = _python(code, tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "same"


def test_cli_help_does_not_import_jax(tmp_path):
    code = (
        "import sys\n"
        "from rigjax.cli import build_parser\n"
        "try:\n"
        "    build_parser().parse_args(['rig', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('jax' in sys.modules)\n"
    )
    r = _python(code, tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"


def test_a_bad_batch_is_refused_before_jax_loads(tmp_path):
    """A pattern or folder with no mesh, or a bad configuration for a batch, is a one-line error
    (exit 1) before JAX is imported; a good batch's meshes are found the same way."""
    (tmp_path / "empty").mkdir()
    (tmp_path / "meshes").mkdir()
    for name in ("b10.obj", "b9.obj", "notes.txt"):
        (tmp_path / "meshes" / name).write_text("")
    code = (
        "import sys\n"
        "from rigjax.cli import _precheck_batch, build_parser, main\n"
        f"d = {str(tmp_path)!r}\n"
        "codes = [main(['rig', d + '/none/*.obj', '--out', d + '/o']),\n"
        "         main(['rig', d + '/empty', '--out', d + '/o']),\n"
        "         main(['rig', d + '/meshes', '--skeleton', 'octopus', '--out', d + '/o'])]\n"
        "args = build_parser().parse_args(['rig', d + '/meshes', '--out', d + '/o'])\n"
        "print(codes, [p.name for p in _precheck_batch(args)], 'jax' in sys.modules)\n"
    )
    r = _python(code, tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[1, 1, 1] ['b9.obj', 'b10.obj'] False", r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("rigjax rig: error: ") for line in lines), r.stderr
    assert "no mesh file matches this pattern" in lines[0] and "no mesh files in this folder" in lines[1]
    assert "octopus" in lines[2], lines[2]
    assert not (tmp_path / "o").exists()


def test_compilation_cache_is_opt_in(tmp_path):
    code = (
        "import jax, rigjax\n"
        "assert not jax.config.jax_compilation_cache_dir\n"
        "p = rigjax.enable_compilation_cache()\n"
        "print(p, jax.config.jax_compilation_cache_dir)\n"
    )
    r = _python(code, tmp_path, env={"RIGJAX_NO_CACHE": "", "RIGJAX_CACHE_DIR": str(tmp_path / "cc")})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(tmp_path / "cc")] * 2


@pytest.mark.slow
def test_rig_runs_in_float64_with_the_users_flag_off(tmp_path):
    """A fresh process with x64 off rigs in float64 and gets this process's (x64 on) answer."""
    ch = procedural.make_biped(seed=3)
    np.savez(tmp_path / "ch.npz", V=ch.vertices, F=ch.faces)
    code = (
        "import jax, json, numpy as np, rigjax\n"
        "assert not jax.config.jax_enable_x64\n"
        f"d = np.load({str(tmp_path / 'ch.npz')!r})\n"
        "r = rigjax.rig((d['V'], d['F']), 'human')\n"
        "assert not jax.config.jax_enable_x64\n"
        "print(json.dumps({'dtype': [str(r.joints.dtype), str(r.weights.dtype)],"
        " 'joints': r.joints.tolist()}))\n"
    )
    r = _python(code, tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["dtype"] == ["float64", "float64"]
    here = rigjax.rig((ch.vertices, ch.faces), "human")
    np.testing.assert_allclose(np.asarray(out["joints"]), here.joints, atol=1e-9)


@pytest.mark.slow
def test_wheel_ships_the_configs_and_works_outside_the_tree(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "dist"), str(ROOT)],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("rigjax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for part in ("stages.toml", "splits.toml", "penalties/pinocchio2007.toml", "skeletons/human.toml",
                 "skeletons/quadruped.toml", "correspondence/cesium_man.toml"):
        assert f"rigjax/configs/{part}" in names, part
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    empty = tmp_path / "empty"
    empty.mkdir()
    code = (
        "import rigjax, rigjax.params\n"
        "assert rigjax.__file__.startswith(" + repr(str(site)) + "), rigjax.__file__\n"
        "o = rigjax.default_options()\n"
        "s = rigjax.load_skeleton('quadruped')\n"
        "print(o.embedding.fat_count, s.n_joints)\n"
    )
    r = _python(code, empty, env={"PYTHONPATH": str(site)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == [str(rigjax.default_options().embedding.fat_count),
                                str(rigjax.load_skeleton("quadruped").n_joints)]
