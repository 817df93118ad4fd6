"""``rigjax demo``: rig and animate a procedural character, with no downloaded data.

The character knows its own ground-truth joints, so the demo also reports how far the rig's
joints are from them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from . import pipeline
from ._x64 import float64
from .deform import axis_angle_to_matrix
from .motion import Motion
from .params import DemoParams, Options, default_options
from .procedural import make_biped, make_quadruped


@float64
def procedural_walk(
    rig, n_frames: int | None = None, fps: float | None = None, *, params: DemoParams | None = None
) -> Motion:
    """A looping walk cycle for a human or quadruped rig, as a :class:`rigjax.motion.Motion`.

    Legs swing about the x axis at the hips' children, knees bend, arms swing opposite to the
    legs. Frames, frame rate and amplitudes (degrees) come from ``params`` (DemoParams, default
    ``default_options().demo``); ``n_frames`` and ``fps`` override them.
    """
    p = default_options().demo if params is None else params
    T = int(p.walk_frames if n_frames is None else n_frames)
    fps = float(p.walk_fps if fps is None else fps)
    names = rig.names
    J = len(names)
    phase = 2 * np.pi * np.arange(T) / T
    rot = np.tile(np.eye(3), (T, J, 1, 1))

    def about_x(deg):
        aa = np.zeros((len(deg), 3))
        aa[:, 0] = np.radians(deg)
        return np.asarray(axis_angle_to_matrix(aa))

    swing, knee, arm = float(p.walk_swing_deg), float(p.walk_knee_deg), float(p.walk_arm_deg)
    for j, n in enumerate(names):
        side = -1.0 if n.startswith("l") or n.startswith("hl") else 1.0
        if n in ("lthigh", "rthigh", "lshoulder", "rshoulder") and rig.skeleton.name != "human":
            # quadruped: front and hind legs in opposite phase, diagonal pairs together
            front = n.endswith("shoulder")
            s = side * (-1.0 if front else 1.0)
            rot[:, j] = about_x(swing * s * np.sin(phase))
        elif n in ("lthigh", "rthigh"):
            rot[:, j] = about_x(swing * side * np.sin(phase))
        elif n in ("lknee", "rknee", "lhknee", "rhknee", "lfknee", "rfknee"):
            rot[:, j] = about_x(knee * np.maximum(0.0, -side * np.sin(phase)))
        elif n in ("lshoulder", "rshoulder"):
            rot[:, j] = about_x(-arm * side * np.sin(phase))
    root = np.zeros((T, 3))
    extent = float(np.ptp(rig.joints, axis=0).max())
    root[:, 1] = 0.01 * extent * np.cos(2 * phase)
    return Motion(
        tuple(names), tuple(rig.skeleton.parents), np.asarray(rig.joints, float), rot, root, fps,
        "<procedural walk>",
    )


@float64
def run_demo(out: Path, kind: str = "biped", verbose: bool = True, *, options: Options | None = None) -> dict:
    """Build a procedural character, rig it, animate it; write the rig, ``walk.glb`` and ``walk.gif``.

    ``options`` (default :func:`rigjax.params.default_options`) are every stage's parameters.
    """
    opts = default_options() if options is None else options
    make = make_biped if kind == "biped" else make_quadruped
    char = make(params=opts.procedural)
    mesh = char.to_mesh(opts.normalize)
    r = pipeline.rig(mesh, char.skeleton, config=opts, verbose=verbose)
    size = float(np.ptp(char.vertices, axis=0).max())
    err = np.linalg.norm(r.joints - char.joints, axis=1) / size
    r.report["ground_truth"] = {
        "joint_error_mean_percent": float(100 * err.mean()),
        "joint_error_max_percent": float(100 * err.max()),
        "worst_joint": char.names[int(err.argmax())],
    }
    refined = r.report.get("placement", {}).get("refined_joints")
    if refined is not None:  # the generator's joints follow the template's convention, not an artist's
        r.report["ground_truth"]["refined_joint_error_mean_percent"] = float(
            100 * np.mean(np.linalg.norm(np.asarray(refined) - char.joints, axis=1) / size))
    out = Path(out)
    r.save(out)
    walk = procedural_walk(r, params=opts.demo)
    pipeline.save_animation(r, walk, out / "walk.glb")
    pipeline.save_animation(r, walk, out / "walk.gif", step=2)
    if verbose:
        t = r.report["timings"]["total"]
        print(
            f"rigged a procedural {kind} ({mesh.n_vertices} vertices, {r.skeleton.n_joints} joints) "
            f"in {t:.2f} s; joint error vs ground truth: mean {100 * err.mean():.2f} %, "
            f"max {100 * err.max():.2f} % ({char.names[int(err.argmax())]}) of the height",
            file=sys.stderr,
        )
        if refined is not None:
            before = r.report["ground_truth"]["refined_joint_error_mean_percent"]
            print(f"  (the generator puts the joints where the template does; before the learned placement, "
                  f"which moves them to where artists put them, the mean was {before:.2f} %)",
                  file=sys.stderr)
        files = "skeleton.out attachment.out rig.glb mesh.obj preview.png report.json walk.glb walk.gif"
        print(f"wrote {out}/: {files}", file=sys.stderr)
    return r.report

