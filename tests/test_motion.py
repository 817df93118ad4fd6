"""Motion files (Pinocchio demo motions, BVH) and retargeting."""

import dataclasses
import types

import numpy as np
import pytest
from conftest import require_shared
from scipy.spatial.transform import Rotation

from rigjax import deform, motion
from rigjax.demo import procedural_walk
from rigjax.errors import MotionError
from rigjax.params import default_options
from rigjax.skeleton import load_skeleton

DEMO = ("walk", "crossWalk", "runAround", "jumpAround", "walkAndSkip")


def _demo(name):
    return require_shared("corpus", "motion", f"{name}.txt")


@pytest.fixture(scope="module")
def walk():
    src = motion.read_pinocchio_motion(_demo("walk"))
    return src, motion.retarget_pinocchio(src)


@pytest.mark.parametrize("name", DEMO)
def test_parse_demo_motions(name):
    path = _demo(name)
    lines = [s for s in path.read_text().splitlines() if s.strip()]
    src = motion.read_pinocchio_motion(path)
    assert src.n_frames == len(lines) > 1000
    assert src.fps == 120.0
    assert src.rotations.shape == (len(lines), 19, 3, 3)
    assert np.all(np.isfinite(src.rotations)) and np.all(np.isfinite(src.translations))
    rtr = np.einsum("tkij,tkil->tkjl", src.rotations, src.rotations)
    np.testing.assert_allclose(rtr, np.broadcast_to(np.eye(3), rtr.shape), atol=1e-12)
    # the first line's numbers, by hand: joint 2's translation is numbers 15..17 of line 1
    first = np.array(lines[0].split(), float)
    np.testing.assert_allclose(src.translations[0, 2], first[15:18])
    np.testing.assert_allclose(Rotation.from_matrix(src.rotations[0, 1]).as_rotvec(), first[6:9], atol=1e-12)


def test_demo_axes_put_the_capture_upright(walk):
    src, _ = walk
    # in our axes the zero-pose legs hang down (-y) and the feet point forward (+z)
    rest = src.rest_positions() @ src.axes.T
    shin = rest[src.index("lankle")] - rest[src.index("lknee")]
    foot = rest[src.index("ltoe")] - rest[src.index("lankle")]
    np.testing.assert_allclose(shin / np.linalg.norm(shin), [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(foot / np.linalg.norm(foot), [0, 0, 1], atol=1e-9)
    # and the file's left leg (lhip) is on the template's left side (negative x)
    x = rest[:, 0] - rest[src.index("pelvis"), 0]
    assert x[src.index("lhip")] < 0 < x[src.index("rhip")]
    assert x[src.index("lshoulder")] < 0 < x[src.index("rshoulder")]


def test_retargeted_walk_alternates_feet_and_keeps_bone_lengths(walk):
    src, m = walk
    human = load_skeleton("human")
    assert m.names == human.names and m.n_frames == src.n_frames and m.fps == 120.0
    P = m.joint_positions()
    rest = human.scaled_positions
    for j in range(1, len(rest)):
        L = np.linalg.norm(P[:, j] - P[:, m.parents[j]], axis=1)
        np.testing.assert_allclose(L, np.linalg.norm(rest[j] - rest[m.parents[j]]), atol=1e-9)
    la, ra = P[:, human.index("lankle"), 1], P[:, human.index("rankle"), 1]
    assert la.max() - la.min() > 0.03 and ra.max() - ra.min() > 0.03  # the feet lift
    assert np.corrcoef(la, ra)[0, 1] < -0.2  # ... out of phase
    d = la - ra
    d = np.convolve(d - d.mean(), np.ones(15) / 15, mode="same")
    crossings = np.count_nonzero(np.diff(np.sign(d)) != 0)
    steps_per_s = crossings / m.duration
    assert 0.8 < steps_per_s < 4.0, steps_per_s  # a walk: one to two steps a second
    # upright, on the ground, and moving
    assert np.all(P[:, human.index("head"), 1] > P[:, human.index("hips"), 1])
    np.testing.assert_allclose(P[..., 1].min(), rest[:, 1].min(), atol=1e-12)
    hips = P[:, human.index("hips")]
    np.testing.assert_allclose(hips[0, [0, 2]], rest[human.index("hips"), [0, 2]], atol=1e-12)
    assert np.linalg.norm(np.diff(hips[:, [0, 2]], axis=0), axis=1).sum() > 10 * 0.28


def test_retargeted_limbs_follow_the_source_directions(walk):
    src, m = walk
    P = m.joint_positions()
    _, S = src.world()
    S = S @ src.axes.T
    pairs = [  # rig (joint, child) <-> file (joint, child)
        (("lthigh", "lknee"), ("lhip", "lknee")),
        (("lknee", "lankle"), ("lknee", "lankle")),
        (("rknee", "rankle"), ("rknee", "rankle")),
        (("lshoulder", "lelbow"), ("lshoulder", "lelbow")),
        (("relbow", "rhand"), ("relbow", "rwrist")),
    ]
    for (a, b), (c, d) in pairs:
        u = P[:, m.names.index(b)] - P[:, m.names.index(a)]
        v = S[:, src.index(d)] - S[:, src.index(c)]
        cos = np.sum(u * v, 1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        assert cos.min() > 1 - 1e-9, (a, b, cos.min())


def test_motion_poses_with_deform(walk):
    _, m = walk
    sl = m.slice(0, 200, 20)
    assert sl.n_frames == 10 and sl.fps == 6.0
    _, pos = deform.forward_kinematics(sl.rotations, sl.rest_joints, sl.parents, sl.root_translation)
    np.testing.assert_allclose(pos, sl.joint_positions(), atol=1e-12)
    q = sl.quaternions()
    _, pos_q = deform.forward_kinematics(q, sl.rest_joints, sl.parents, sl.root_translation)
    np.testing.assert_allclose(pos_q, pos, atol=1e-12)


def test_malformed_demo_file_names_file_and_line(tmp_path):
    good = " ".join(["0"] * 114)
    p = tmp_path / "bad.txt"
    p.write_text(f"# comment\n{good}\n{' '.join(['0'] * 113)}\n")
    with pytest.raises(MotionError, match=r"bad\.txt:3: expected 114 numbers, found 113"):
        motion.read_pinocchio_motion(p)
    p.write_text(f"{good}\n{good[:-1]}x\n")
    with pytest.raises(MotionError, match=r"bad\.txt:2: 'x' is not a number"):
        motion.read_pinocchio_motion(p)
    p.write_text("\n\n")
    with pytest.raises(MotionError, match="empty file"):
        motion.read_pinocchio_motion(p)
    p.write_text("# only a comment\n")
    with pytest.raises(MotionError, match="no motion frames"):
        motion.read_pinocchio_motion(p)
    with pytest.raises(MotionError, match="cannot read"):
        motion.read_pinocchio_motion(tmp_path / "missing.txt")


# --------------------------------------------------------------------------- BVH


def _random_source(rng, T=12):
    """A small skeleton with a branch and End Sites, random rotations and root path."""
    names = ("Hips", "Spine", "Head", "Head_end", "LeftLeg", "LeftFoot", "LeftFoot_end")
    names += ("RightLeg", "RightLeg_end")
    parents = (-1, 0, 1, 2, 0, 4, 5, 0, 7)
    end = tuple(n.endswith("_end") for n in names)
    off = rng.normal(size=(9, 3))
    off[0] = [0.0, 1.0, 0.0]
    rot = Rotation.random(T * 9, random_state=rng).as_matrix().reshape(T, 9, 3, 3)
    rot[:, np.array(end)] = np.eye(3)
    tr = np.repeat(off[None], T, 0)
    tr[:, 0] = rng.normal(size=(T, 3))
    return motion.SourceMotion(names, parents, off, rot, tr, 30.0, "random", end)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_bvh_round_trip(tmp_path, order):
    src = _random_source(np.random.default_rng(5))
    p = motion.write_bvh(tmp_path / "r.bvh", src, order=order)
    back = motion.read_bvh(p)
    assert back.names == src.names and back.parents == src.parents and back.end_site == src.end_site
    assert back.n_frames == src.n_frames and back.fps == pytest.approx(30.0)
    np.testing.assert_allclose(back.offsets, src.offsets, atol=1e-6)
    np.testing.assert_allclose(back.rotations, src.rotations, atol=1e-6)
    np.testing.assert_allclose(back.translations[:, 0], src.translations[:, 0], atol=1e-6)
    np.testing.assert_allclose(back.world()[1], src.world()[1], atol=1e-5)


_TINY = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {order}
  JOINT child
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 0 0 0 0 0 0
0 0 0 {angles} 0 0 0
"""


def _tiny(order, angles):
    return _TINY.replace("{order}", order).replace("{angles}", angles)


def test_bvh_channel_order_by_hand(tmp_path):
    p = tmp_path / "t.bvh"
    # Zrotation 90 then Xrotation 90: R = Rz Rx takes the child's offset (0,1,0) to (0,0,1)
    p.write_text(_tiny("Zrotation Xrotation Yrotation", "90 90 0"))
    src = motion.read_bvh(p)
    assert src.fps == pytest.approx(25.0) and src.names == ("root", "child", "child_end")
    _, pos = src.world()
    np.testing.assert_allclose(pos[0, 1], [1, 3, 3])  # frame 0: translated by the position channels
    np.testing.assert_allclose(pos[1, 1], [0, 0, 1], atol=1e-12)
    # the other order, R = Rx Rz: (0,1,0) -> (-1,0,0)
    p.write_text(_tiny("Xrotation Zrotation Yrotation", "90 90 0"))
    _, pos = motion.read_bvh(p).world()
    np.testing.assert_allclose(pos[1, 1], [-1, 0, 0], atol=1e-12)


def test_malformed_bvh_names_file_and_line(tmp_path):
    p = tmp_path / "bad.bvh"
    text = _tiny("Zrotation Xrotation Yrotation", "90 90 0")
    p.write_text(text.replace("0 0 0 90 90 0 0 0 0", "0 0 0 90 90 0 0 0"))
    with pytest.raises(MotionError, match=r"bad\.bvh:20: expected 9 channel values, found 8"):
        motion.read_bvh(p)
    p.write_text(text.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"))
    with pytest.raises(MotionError, match=r"bad\.bvh:9: unknown channel 'Wrotation'"):
        motion.read_bvh(p)
    p.write_text(text.replace("Frames: 2", "Frames: 3"))
    with pytest.raises(MotionError, match=r"'Frames: 3' but 2 frame lines"):
        motion.read_bvh(p)
    p.write_text(text.replace("MOTION", "").replace("Frames: 2", ""))
    with pytest.raises(MotionError, match="no MOTION"):
        motion.read_bvh(p)
    p.write_text(text.replace("    End Site\n", "    Ending\n"))
    with pytest.raises(MotionError, match=r"bad\.bvh:10: expected JOINT, End Site or '}', found 'Ending'"):
        motion.read_bvh(p)


_BINARY = bytes(range(256)) * 4  # NUL bytes and invalid UTF-8
_DEEP = "".join(f"{{ OFFSET 0 0 0 CHANNELS 0 JOINT j{i}\n" for i in range(3000))  # 3000 levels


@pytest.mark.parametrize("suffix", [".txt", ".bvh"])
@pytest.mark.parametrize(
    "data, message",
    [
        (_BINARY, "binary file"),
        (b"\x89PNG\r\n\x1a\n" + b"\xff" * 40, "binary file"),
        (b"", "empty file"),
        (b"  \n\r\n", "empty file"),
    ],
)
def test_binary_and_empty_files_are_motion_errors(tmp_path, suffix, data, message):
    p = tmp_path / f"m{suffix}"
    p.write_bytes(data)
    human = load_skeleton("human")
    with pytest.raises(MotionError, match=message) as e:
        motion.load_motion(p, human.scaled_positions, human.names, human.parents)
    assert str(p) in str(e.value) and "\n" not in str(e.value)
    assert p.read_bytes() == data


def test_demo_file_with_bom_crlf_reads_like_plain(tmp_path):
    rows = "\n".join(" ".join(f"{0.01 * (i + k):.3f}" for k in range(114)) for i in range(3)) + "\n"
    plain, dos = tmp_path / "a.txt", tmp_path / "b.txt"
    plain.write_text(rows)
    dos.write_bytes(b"\xef\xbb\xbf" + rows.replace("\n", "\r\n").encode())
    a, b = motion.read_pinocchio_motion(plain), motion.read_pinocchio_motion(dos)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    np.testing.assert_array_equal(a.translations, b.translations)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t[: t.index("  JOINT child")] + "MOTION\nFrames: 1\nFrame Time: 0.04\n0 0 0 0 0 0\n",
         "unexpected end of file"),  # truncated hierarchy
        (lambda t: t.replace("OFFSET 0 1 0\n    CHANNELS", "OFFSET 0 nan 0\n    CHANNELS"), "non-finite"),
        (lambda t: t.replace("0 0 0 90 90 0 0 0 0", "0 0 0 90 inf 0 0 0 0"), "non-finite"),
        (lambda t: t.replace("OFFSET 0 1 0\n    CHANNELS", "OFFSET 1e300 0 0\n    CHANNELS"), "too large"),
        (lambda t: t.replace("Frame Time: 0.04", "Frame Time: inf"), "frame rate"),
        (lambda t: t.replace("Frame Time: 0.04", "Frame Time: 1e-320"), "frame rate"),
        (lambda t: t.replace("CHANNELS 3 Zrotation", "CHANNELS \u00b3 Zrotation"), "not an integer"),
        (lambda t: t.replace("Frames: 2", "Frames: " + "9" * 5000), "expected 'Frames"),
        (lambda t: "HIERARCHY\nROOT r\n" + _DEEP + "MOTION\n", "nested too deeply"),
    ],
)
def test_malformed_bvh_values_are_motion_errors(tmp_path, edit, message):
    p = tmp_path / "bad.bvh"
    p.write_text(edit(_tiny("Zrotation Xrotation Yrotation", "90 90 0")))
    with pytest.raises(MotionError, match=message):
        motion.read_bvh(p)


def test_demo_values_that_overflow_are_motion_errors(tmp_path):
    p = tmp_path / "big.txt"
    row = ["0"] * 114
    row[0:3] = ["1e308"] * 3  # a rotation vector whose length overflows
    p.write_text(" ".join(row) + "\n")
    with pytest.raises(MotionError, match="too large"):
        motion.read_pinocchio_motion(p)


def test_bvh_retargeted_onto_its_own_skeleton_reproduces_it(tmp_path):
    src = _random_source(np.random.default_rng(6))
    back = motion.read_bvh(motion.write_bvh(tmp_path / "s.bvh", src))
    rig = motion.retarget(
        back, back.names, back.parents, back.rest_positions(), scale=1.0, ground=False, start_at_rest=False
    )
    np.testing.assert_allclose(rig.joint_positions(), src.world()[1], atol=1e-5)


def test_bvh_retarget_by_name_map_scales_the_root_path(tmp_path):
    src = _random_source(np.random.default_rng(7))
    rig_names = tuple(f"rig_{n}" for n in src.names)
    rest = src.rest_positions() * 2.0  # same shape, twice the size
    jmap = {f"rig_{n}": n for n in ("Hips", "Spine", "LeftLeg", "RightLeg", "LeftFoot")}
    rig_par = src.parents
    rig = motion.retarget(src, rig_names, rig_par, rest, jmap, ground=False)
    P = rig.joint_positions()
    _, S = src.world()
    # the leg-length ratio is 2: the root path is doubled, starting at the rest place
    np.testing.assert_allclose(P[:, 0], rest[0] + 2.0 * (S[:, 0] - S[0, 0]), atol=1e-9)
    # every mapped joint with one child points its child like the source
    for c, d in [("Spine", "Head"), ("LeftLeg", "LeftFoot"), ("RightLeg", "RightLeg_end")]:
        u = P[:, rig_names.index("rig_" + d)] - P[:, rig_names.index("rig_" + c)]
        v = S[:, src.index(d)] - S[:, src.index(c)]
        np.testing.assert_allclose(u, 2.0 * v, atol=1e-9)


def test_retargeted_walk_survives_a_bvh_round_trip(tmp_path, walk):
    _, m = walk
    sl = m.slice(0, 240, 8)
    back = motion.read_bvh(motion.write_bvh(tmp_path / "walk.bvh", sl))
    again = motion.retarget(
        back, sl.names, sl.parents, sl.rest_joints, scale=1.0, ground=False, start_at_rest=False
    )
    np.testing.assert_allclose(again.joint_positions(), sl.joint_positions(), atol=1e-6)


def test_load_motion_dispatches_on_suffix(tmp_path, walk):
    _, m = walk
    p = motion.write_bvh(tmp_path / "w.bvh", m.slice(0, 40, 4))
    with pytest.raises(MotionError, match="needs the rig"):
        motion.load_motion(p)
    got = motion.load_motion(p, m.rest_joints, m.names, m.parents)
    assert got.n_frames == 10
    with pytest.raises(MotionError, match="18-joint human"):
        motion.retarget_pinocchio(motion.read_bvh(p), m.rest_joints[:5], m.names[:5], m.parents[:5])


def test_reference_pitch_makes_planted_feet_flat(walk):
    src, m = walk

    def planted_pitch(mm):
        P = mm.joint_positions()
        a, f = P[:, mm.names.index("lankle")], P[:, mm.names.index("lfoot")]
        planted = a[:, 1] < a[:, 1].min() + 0.005
        seg = f[planted] - a[planted]
        return np.degrees(np.arcsin(seg[:, 1] / np.linalg.norm(seg, axis=1)))

    flat = planted_pitch(m)
    raw = planted_pitch(motion.retarget_pinocchio(src, reference_pitch={}))
    assert abs(np.median(flat)) < 10.0
    assert np.median(raw) < -15.0  # without the reference the toes point down


def test_motion_params_reach_the_reader_and_the_retargeting(walk):
    src, m = walk
    base = default_options().motion
    # The default axes: a rotation by pinocchio_angle about pinocchio_axis (scipy, independently).
    axis = np.asarray(base.pinocchio_axis) / np.linalg.norm(base.pinocchio_axis)
    expect = Rotation.from_rotvec(axis * base.pinocchio_angle).as_matrix()
    np.testing.assert_allclose(src.axes, expect, atol=1e-12)
    raw = dataclasses.replace(base, pinocchio_fps=60.0, pinocchio_unit=1.0, pinocchio_angle=0.0)
    other = motion.read_pinocchio_motion(_demo("walk"), raw)
    assert other.fps == 60.0 and other.unit == 1.0
    np.testing.assert_allclose(other.axes, np.eye(3), atol=1e-15)
    np.testing.assert_array_equal(other.rotations, src.rotations)
    # A zero foot pitch is the retargeting without a reference pitch.
    flat = dataclasses.replace(base, pinocchio_foot_pitch_deg=0.0)
    no_pitch = motion.retarget_pinocchio(src, params=flat)
    unpitched = motion.retarget_pinocchio(src, reference_pitch={})
    np.testing.assert_allclose(no_pitch.rotations, unpitched.rotations)
    assert np.abs(no_pitch.rotations - m.rotations).max() > 1e-3
    # load_motion hands the object to both.
    assert motion.load_motion(_demo("walk"), params=raw).fps == 60.0


def test_procedural_walk_follows_demo_params():
    human = load_skeleton("human")
    rig = types.SimpleNamespace(names=human.names, skeleton=human, joints=human.scaled_positions)
    base = default_options().demo
    w = procedural_walk(rig)
    assert w.n_frames == base.walk_frames and w.fps == base.walk_fps
    still = dataclasses.replace(
        base, walk_frames=6, walk_fps=10.0, walk_swing_deg=0.0, walk_knee_deg=0.0, walk_arm_deg=0.0
    )
    s = procedural_walk(rig, params=still)
    assert s.n_frames == 6 and s.fps == 10.0
    np.testing.assert_allclose(s.rotations, np.broadcast_to(np.eye(3), s.rotations.shape), atol=1e-12)
    # The thigh swings by walk_swing_deg at a quarter period.
    swing = dataclasses.replace(still, walk_frames=8, walk_swing_deg=30.0)
    r = procedural_walk(rig, params=swing).rotations[2, human.index("lthigh")]
    assert np.degrees(np.arccos((np.trace(r) - 1) / 2)) == pytest.approx(30.0)
    assert procedural_walk(rig, n_frames=4, params=swing).n_frames == 4
