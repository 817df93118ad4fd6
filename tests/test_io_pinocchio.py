"""skeleton.out / attachment.out: byte-for-byte against the original's files, rounding, typed errors."""

import numpy as np
import pytest
from conftest import require_shared

from rigjax.errors import RigError, SkinningError
from rigjax.io.pinocchio import (
    format_exact,
    format_number,
    read_attachment_out,
    read_skeleton_out,
    round_weight,
    write_attachment_out,
    write_skeleton_out,
)
from rigjax.skeleton import load_skeleton

REF_NAMES = ["test", "cheb"] + [f"Model{i}" for i in range(1, 9)]


@pytest.mark.parametrize("name", REF_NAMES)
def test_skeleton_out_round_trip_is_byte_identical(name, tmp_path):
    src = require_shared("reference", "pinocchio", f"{name}_skeleton.out")
    joints, parents = read_skeleton_out(src)
    assert joints.shape == (18, 3) and parents[0] == -1 and (parents[1:] < np.arange(1, 18)).all()
    out = write_skeleton_out(tmp_path / "skeleton.out", joints, parents)
    assert out.read_bytes() == src.read_bytes()


@pytest.mark.parametrize("name", ["test", "cheb", "Model1"])
def test_attachment_out_round_trip_is_byte_identical(name, tmp_path):
    src = require_shared("reference", "pinocchio", f"{name}_attachment.out")
    W = read_attachment_out(src)
    assert W.shape[1] == 17
    # The original's rows sum to 1 up to its 1e-4 rounding.
    assert np.abs(W.sum(axis=1) - 1).max() <= 17 * 0.5e-4
    out = write_attachment_out(tmp_path / "attachment.out", W)
    assert out.read_bytes() == src.read_bytes()


def test_attachment_lines_match_reference_text(tmp_path):
    """Writing the first reference lines' values (perturbed below the rounding) gives the same text."""
    src = require_shared("reference", "pinocchio", "test_attachment.out")
    lines = src.read_text().splitlines(keepends=True)[:50]
    W = np.array([[float(t) for t in ln.split()] for ln in lines])
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-0.4e-4, 0.4e-4, W.shape)
    Wj = np.clip(W + jitter, 0, None)
    out = write_attachment_out(tmp_path / "a.out", Wj)
    assert out.read_text().splitlines(keepends=True) == lines


def test_cpp_ostream_formatting():
    # What `std::cout << double` prints by default (6 significant digits, %g rules).
    cases = {
        0.0: "0",
        0.97: "0.97",
        0.0002: "0.0002",
        1.0: "1",
        -0.0531414: "-0.0531414",
        0.730573: "0.730573",
        1.5142: "1.5142",
        1234567.0: "1.23457e+06",
        1e-5: "1e-05",
        -1.82626123: "-1.82626",
        100.0: "100",
    }
    for x, s in cases.items():
        assert format_number(x) == s


def test_weight_rounding_and_trailing_space(tmp_path):
    w = np.array([[0.12345, 0.00004, 0.99996, 0.00005, 0.5]])
    np.testing.assert_allclose(round_weight(w), [[0.1235, 0.0, 1.0, 0.0001, 0.5]])
    text = write_attachment_out(tmp_path / "a.out", w).read_text()
    assert text == "0.1235 0 1 0.0001 0.5 \n"
    np.testing.assert_allclose(read_attachment_out(tmp_path / "a.out"), [[0.1235, 0, 1, 0.0001, 0.5]])


def test_skeleton_write_read_values(tmp_path):
    J = np.array([[0.0, 1.0, 2.0], [-0.125, 3.14159265, 1e-7], [10.5, -2.0, 0.333333333]])
    P = np.array([-1, 0, 1])
    path = write_skeleton_out(tmp_path / "s.out", J, P)
    assert path.read_text().splitlines()[1] == "1 -0.125 3.14159265 1e-07 0"  # %g, more digits if needed
    J2, P2 = read_skeleton_out(path)
    np.testing.assert_array_equal(J2, J)
    assert P2.tolist() == P.tolist()


def test_format_exact_is_cpp_text_or_the_fewest_exact_digits():
    rng = np.random.default_rng(3)
    xs = np.concatenate([rng.normal(size=200) * 10.0 ** rng.integers(-8, 9, 200), [0.0, -0.0, 1e7 + 0.1]])
    for x in xs:
        s = format_exact(x)
        assert float(s) == x
        if float(format_number(x)) == x:
            assert s == format_number(x)  # what the original prints, when that is exact
        else:
            n = len(s.lstrip("-").split("e")[0].replace(".", "").lstrip("0"))
            assert float(f"{x:.{n - 1}g}") != x  # one digit fewer would not read back
    assert format_exact(1234567.0) == "1234567" and format_exact(1234570.0) == "1.23457e+06"


def test_skeleton_out_keeps_joints_at_a_large_offset(tmp_path):
    human = load_skeleton("human")
    J = human.scaled_positions * 1.7 + np.array([1e7, -2.5e7, 3e7])
    path = write_skeleton_out(tmp_path / "s.out", J, human.parents)
    J2, _ = read_skeleton_out(path)
    np.testing.assert_array_equal(J2, J)
    assert np.abs(J2 - J).max() <= 1e-6


@pytest.mark.parametrize(
    "text, where",
    [
        ("0 0 0 0 -1\n1 0 0 0\n", ":2:"),  # missing field
        ("0 0 0 0 -1\n1 0 x 0 0\n", ":2:"),  # not a number
        ("0 0 0 0 -1\n2 0 0 0 0\n", ":2:"),  # index out of order
        ("0 0 0 0 -1\n1 0 0 0 1\n", ":2:"),  # parent not an earlier joint
        ("0 0 0 0 3\n", ":1:"),  # root with a parent
        ("0 0 nan 0 -1\n", ":1:"),  # non-finite
        ("", ""),  # no joints
    ],
)
def test_read_skeleton_out_errors_name_file_and_line(tmp_path, text, where):
    path = tmp_path / "bad_skeleton.out"
    path.write_text(text)
    with pytest.raises(SkinningError) as e:
        read_skeleton_out(path)
    assert "bad_skeleton.out" in str(e.value) and where in str(e.value)
    assert isinstance(e.value, RigError) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "text, where",
    [
        ("0.5 0.5 \n1 0 0 \n", ":2:"),  # ragged
        ("0.5 0.5 \n0.5 abc \n", ":2:"),  # not a number
        ("0.5 1.5 \n", ":1:"),  # out of [0, 1]
        ("0.5 nan \n", ":1:"),
        ("0.5 0.5 \n\n1 0 \n", ":2:"),  # empty line
        ("", ""),
    ],
)
def test_read_attachment_out_errors_name_file_and_line(tmp_path, text, where):
    path = tmp_path / "bad_attachment.out"
    path.write_text(text)
    with pytest.raises(SkinningError) as e:
        read_attachment_out(path)
    assert "bad_attachment.out" in str(e.value) and where in str(e.value)


def test_read_attachment_checks_bone_count(tmp_path):
    path = tmp_path / "a.out"
    path.write_text("0.5 0.5 \n")
    assert read_attachment_out(path, n_bones=2).shape == (1, 2)
    with pytest.raises(SkinningError, match=r"a.out:1: 2 weights, expected 3"):
        read_attachment_out(path, n_bones=3)


def test_missing_file_and_bad_arrays(tmp_path):
    with pytest.raises(SkinningError, match="no such file"):
        read_skeleton_out(tmp_path / "nope.out")
    with pytest.raises(SkinningError, match="no such file"):
        read_attachment_out(tmp_path / "nope.out")
    with pytest.raises(SkinningError):
        write_skeleton_out(tmp_path / "s.out", np.zeros((3, 2)), [-1, 0, 1])
    with pytest.raises(SkinningError):
        write_skeleton_out(tmp_path / "s.out", np.full((2, 3), np.nan), [-1, 0])
    with pytest.raises(SkinningError):
        write_attachment_out(tmp_path / "a.out", np.array([[np.nan, 1.0]]))
