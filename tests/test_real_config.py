"""davs.real.config: the shipped example, and clear errors for bad files."""

import json
import tomllib

import numpy as np
import pytest

from davs.real.config import (
    EXAMPLE_CONFIG,
    ConfigError,
    example_text,
    load_config,
    parse_config,
)


def test_example_loads_and_is_json_serialisable():
    cfg = load_config()
    assert cfg.source == str(EXAMPLE_CONFIG)
    assert cfg.scale_m_per_unit == 0.2 and cfg.radius_m == 0.6
    assert cfg.radius_units == pytest.approx(3.0)  # the sim's sphere radius
    assert cfg.perceiver.host != cfg.actor.host
    assert cfg.soi_source == "overhead"
    json.dumps(cfg.to_dict())
    np.testing.assert_allclose(cfg.perceiver.T_world_base.matrix()[:3, 3], [1.0, 0.0, 0.0])
    # The example's intrinsics are a D435's colour stream at 640 x 480.
    h, v = cfg.camera.intrinsics().fov_deg
    assert 54 < h < 56 and 42 < v < 43.5


def _edit(old: str, new: str) -> dict:
    text = example_text()
    assert old in text, old
    return tomllib.loads(text.replace(old, new, 1))


@pytest.mark.parametrize("old,new,message", [
    ("scale_m_per_unit = 0.2", "scale_m_per_unit = -0.2", "scale_m_per_unit: must be positive"),
    ("scale_m_per_unit = 0.2", "scale_m_per_unit = nan", "must be a finite number"),
    ("scale_m_per_unit = 0.2", "", "scale_m_per_unit: missing"),
    ('soi_source = "overhead"', 'soi_source = "above"', "soi_source: 'above' is not allowed"),
    ("radius_m = 0.6", 'radius_m = "0.6"', "[sphere]: radius_m: must be a finite number"),
    ('host = "192.168.1.10"', 'host = ""', "[perceiver]: host: must name"),
    ("speed_mps = 0.15", "speed_mps = 0.15\nspeedy = 1", "[perceiver]: unknown keys ['speedy']"),
    ("pitch_deg = [-89.0, -30.0]", "pitch_deg = [-30.0, -89.0]", "[limits]: pitch_deg: must be"),
    ("pitch_deg = [-89.0, -30.0]", "pitch_deg = [-89.0, 10.0]", "above the centre"),
    ("yaw_deg = [45.0, 135.0]", "yaw_deg = [45.0]", "yaw_deg: must be a list of 2"),
    ("xyz_m = [1.0, 0.0, 0.0]", "xyz_m = [1.0, 0.0]", "T_world_perceiverbase: xyz_m: must be"),
    ("box_high_world_m = [0.38, 0.1, 0.62]", "box_high_world_m = [0.38, -0.2, 0.62]",
     "[actor]: box_low_world_m: every low"),
    ("rest_world_m = [0.18, 0.0, 0.42]", "rest_world_m = [0.18, 0.0, 0.9]",
     "rest_world_m [0.18, 0.0, 0.9] lies outside the actor's box"),
    ("high_world_m = [1.3, -0.5, 1.5]", "high_world_m = [1.3, 0.5, 1.5]",
     "[keep_out] contains the camera pose"),
    ("cx = 319.5", "cx = 700.0", "[camera]: cx: must lie in [0, width=640)"),
    ("rim_hsv_low = [40, 80, 40]", "rim_hsv_low = [40, 80, 300]", "rim_hsv_low: must be 3"),
    ("rim_hsv_low = [40, 80, 40]", "rim_hsv_low = [90, 80, 40]", "must not exceed"),
    ("connect_timeout_s = 3.0", "connect_timeout_s = 30.0", "connect_timeout_s: must lie"),
    ("soi_points = 36", "soi_points = 2", "soi_points: must be an integer in [3, 720]"),
    ("max_rim_points = 4000", "max_rim_points = 100",
     "[perception]: max_rim_points: must be at least 3 x soi_points = 108"),
    ("[overhead]", "[overhead2]", "top level: overhead: missing"),
])
def test_bad_values_name_table_and_key(old, new, message):
    with pytest.raises(ConfigError) as exc:
        parse_config(_edit(old, new), "rig.toml")
    assert message in str(exc.value)
    assert str(exc.value).startswith("rig.toml: ")


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the config"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("scale_m_per_unit = [")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_config(bad)
    ok = tmp_path / "ok.toml"
    ok.write_text(example_text())
    assert load_config(ok).source == str(ok)


def test_a_config_that_is_not_utf8_is_a_config_error(tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_bytes(b"\xff\xfe\x00\x80")
    with pytest.raises(ConfigError, match="b.toml: not UTF-8 text") as info:
        load_config(bad)
    assert "\n" not in str(info.value)


_PERCEPTION = "visibility_tolerance_units = 0.1"
_RING = "[[0.1, -0.1, 0.26], [0.15, 0.0, 0.26], [0.1, 0.1, 0.26], [0.05, 0.0, 0.26]]"


def test_the_prior_soi_is_optional_inline_or_a_file(tmp_path):
    assert load_config().perception.prior_soi_world_m is None  # default: the sim tote's
    cfg = parse_config(_edit(_PERCEPTION, f"{_PERCEPTION}\nprior_soi_world_m = {_RING}"))
    assert cfg.perception.prior_soi_world_m[1] == (0.15, 0.0, 0.26)
    json.dumps(cfg.to_dict())
    # a file of x y z lines (commas allowed, # comments), relative to the config's folder
    (tmp_path / "rim.txt").write_text("# rim at rest, m\n0.1 -0.1 0.26\n0.15, 0.0, 0.26\n"
                                      "0.1 0.1 0.26  # third\n\n0.05 0 0.26\n")
    toml = tmp_path / "rig.toml"
    toml.write_text(example_text().replace(_PERCEPTION,
                                           f'{_PERCEPTION}\nprior_soi_file = "rim.txt"'))
    assert load_config(toml).perception.prior_soi_world_m == \
        cfg.perception.prior_soi_world_m


@pytest.mark.parametrize("line,message", [
    ("prior_soi_world_m = [[0.1, 0.0, 0.26], [0.1, nan, 0.26], [0.0, 0.1, 0.26]]",
     "[perception]: prior_soi_world_m: must be a list of at least 3 points [x, y, z] of "
     "finite numbers (world frame, m); point 1 is [0.1, nan, 0.26]"),
    ("prior_soi_world_m = [[0.1, 0.0, 0.26], [0.0, 0.1, 0.26]]",
     "prior_soi_world_m: must be a list of at least 3 points [x, y, z] of finite numbers "
     "(world frame, m), got 2 point(s)"),
    ("prior_soi_world_m = [[0.1, 0.0], [0.0, 0.1, 0.2], [0.0, 0.0, 0.2]]", "point 0 is [0.1"),
    ("prior_soi_world_m = 3", "got 3"),
    (f'prior_soi_world_m = {_RING}\nprior_soi_file = "rim.txt"',
     "prior_soi_file: give one of prior_soi_world_m and prior_soi_file, not both"),
    ('prior_soi_file = "no_such_rim.txt"', "prior_soi_file: cannot read no_such_rim.txt"),
    # collinear: no ring, so no DAVS
    ("prior_soi_world_m = [[0.1, -0.1, 0.26], [0.1, 0.0, 0.26], [0.1, 0.1, 0.26]]",
     "[perception]: the prior SOI gives no DAVS"),
    # below V0: a ring the camera can never look into
    ("prior_soi_world_m = [[0.1, 0, -0.2], [0, 0.1, -0.2], [-0.1, 0, -0.2], [0, -0.1, -0.2]]",
     "[perception]: the prior SOI must lie above the sphere centre (z > 0 m); point 0 is "
     "[0.1, 0.0, -0.2]"),
])
def test_a_bad_prior_soi_is_one_config_error_line(line, message):
    try:
        parse_config(_edit(_PERCEPTION, f"{_PERCEPTION}\n{line}"), "rig.toml")
    except ConfigError as exc:
        assert message in str(exc) and "\n" not in str(exc), str(exc)
        assert str(exc).startswith("rig.toml: ")
    else:
        pytest.fail(f"accepted {line!r}")


def test_a_bad_line_in_the_prior_soi_file_names_the_line(tmp_path):
    (tmp_path / "rim.txt").write_text("0.1 0 0.26\n0.1 zero 0.26\n")
    toml = tmp_path / "rig.toml"
    toml.write_text(example_text().replace(_PERCEPTION,
                                           f'{_PERCEPTION}\nprior_soi_file = "rim.txt"'))
    with pytest.raises(ConfigError, match=r"rim.txt line 2: not numbers: '0.1 zero 0.26'"):
        load_config(toml)
