"""Stage parameter objects: the packaged defaults, user files laid over them, and the schema."""

import dataclasses
import tomllib

import pytest

from rigjax import params
from rigjax._config import packaged
from rigjax.errors import ConfigError


def test_defaults_are_the_packaged_toml():
    opts = params.default_options()
    raw = tomllib.loads(packaged("stages.toml").read_text())
    for section, table in raw.items():
        obj = getattr(opts, section)
        for key, value in table.items():
            got = getattr(obj, key)
            if isinstance(value, dict):
                assert dict(got) == value
            elif isinstance(value, list):
                assert list(got) == value
            else:
                assert got == value, (section, key)
    pen = tomllib.loads(packaged("penalties", "pinocchio2007.toml").read_text())
    assert list(opts.weights.discrete) == pen["discrete"]["weights"]
    assert list(opts.weights.refine) == pen["refine"]["weights"]


def test_every_field_has_a_default_in_the_toml():
    raw = tomllib.loads(packaged("stages.toml").read_text())
    for section, cls in params._STAGES.items():
        assert {f.name for f in dataclasses.fields(cls)} == set(raw[section]), section


def test_user_file_overrides_only_what_it_names(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[embedding]\nbeam_width = 0\n[refine]\nweights = [1, 2, 3, 4]\nrtol = 1e-6\n")
    opts = params.load_options(p)
    base = params.default_options()
    assert opts.embedding.beam_width == 0
    assert opts.embedding.fat_count == base.embedding.fat_count
    assert opts.refine.rtol == 1e-6 and opts.refine.atol == base.refine.atol
    assert opts.weights.refine == (1.0, 2.0, 3.0, 4.0)
    assert opts.weights.discrete == base.weights.discrete
    assert opts.source == str(p)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[embeding]\nbeam_width = 3\n", ["unknown section [embeding]", "did you mean 'embedding'"]),
        ("[embedding]\nbeam_widht = 3\n", ["unknown key 'beam_widht'", "did you mean 'beam_width'"]),
        ("beam_width = 3\n", ["top-level key 'beam_width' must be inside a table", "[embedding]"]),
        ("[embedding]\nbeam_width = -1\n", ["beam_width must be >= 0", "-1"]),
        ("[embedding]\nbeam_width = \"wide\"\n", ["beam_width must be an integer", "'wide'"]),
        ("[embedding]\nbeam_width = 2.5\n", ["beam_width must be an integer"]),
        ("[embedding]\nbeam_width = true\n", ["beam_width must be an integer"]),
        ("[field]\ntolerance = 0\n", ["tolerance must be >= 0.0005"]),
        ("[field]\nmax_depth = 40\n", ["max_depth must be <= 12"]),
        ("[spheres]\nmax_spheres = 10000000\n", ["max_spheres must be <= 20000"]),
        ("[refine]\nrtol = nan\n", ["rtol must be finite"]),
        ("[refine]\nsolver = \"newton\"\n", ["solver must be one of"]),
        ("[discrete]\nweights = [1, 2]\n", ["discrete must have 9 numbers"]),
        ("[discrete]\nweights = [1, 1, 1, 1, 1, 1, 1, 1, -1]\n", ["discrete[8] must be >= 0"]),
        ("[discrete]\nweight = [1, 1, 1, 1, 1, 1, 1, 1, 1]\n", ["unknown key 'weight'", "'weights'"]),
        ("[discrete]\nnames = [\"a\"]\nweights = [1, 1, 1, 1, 1, 1, 1, 1, 1]\n", ["names must be"]),
        ("[procedural.biped]\nhead_radiu = 0.1\n", ["unknown key 'head_radiu'", "'head_radius'"]),
        ("[skin]\nlipschitz_skip = 1\n", ["lipschitz_skip must be true or false"]),
        ("[preview]\nsize = [10, 10, 10]\n", ["size must have 2 numbers"]),
    ],
)
def test_bad_files_name_the_file_and_the_key(tmp_path, text, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        params.load_options(p)
    msg = str(e.value)
    assert msg.startswith(str(p)), msg
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        params.load_options(tmp_path / "missing.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not valid TOML"):
        params.load_options(tmp_path / "bin.toml")
    with pytest.raises(ConfigError, match="is a folder"):
        params.load_options(tmp_path)


def test_objects_are_frozen_and_replaceable():
    opts = params.default_options()
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.field.tolerance = 0.1
    f2 = dataclasses.replace(opts.field, tolerance=0.01)
    assert f2.tolerance == 0.01 and opts.field.tolerance != 0.01
    assert opts.replace(field=f2).field is f2


def test_options_from_dict_validates_too():
    o = params.options_from_dict({"embedding": {"beam_width": 4}})
    assert o.embedding.beam_width == 4
    with pytest.raises(ConfigError, match="beam_width must be >= 0"):
        params.options_from_dict({"embedding": {"beam_width": -5}})
