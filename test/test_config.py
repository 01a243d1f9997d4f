"""Configuration: every bad value fails with one ConfigError naming the parameter, the
value and the allowed range; the shipped files load; files layer key by key.

The allowed ranges come from the field metadata of uam_control/config.py (``check``:
pos "> 0", nonneg ">= 0", unit_open "in the open interval (0, 1)"); the expected messages
below are those ranges, so a check that is dropped or loosened fails here.
"""
from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import pytest
import yaml

from uam_control.config import (CASES, CONTROLLERS, Config, ConfigError, config_dir,
                                describe_parameters, flatten, from_dict, load_config,
                                profile_path, read_params_file, to_dict)

pytestmark = pytest.mark.unit

CFG = load_config()


# ----------------------------------------------------------------------------- helpers

def _expect(overrides: dict, name: str, value: str, allowed: str) -> ConfigError:
    """``CFG.with_overrides(overrides)`` fails naming ``name = value`` and ``allowed``."""
    with pytest.raises(ConfigError) as ei:
        CFG.with_overrides(overrides)
    msg = str(ei.value)
    assert f"{name} = {value}" in msg, msg
    assert allowed in msg, msg
    return ei.value


def _write_params(path: Path, params: dict, node: str = "/**") -> Path:
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}))
    return path


def _nested(dotted: str, value) -> dict:
    """'a.b.c', v -> {'a': {'b': {'c': v}}}."""
    out: dict = value
    for part in reversed(dotted.split(".")):
        out = {part: out}
    return out


def test_config_error_is_a_value_error():
    # Callers that catch ValueError (argparse-style tools) also catch configuration mistakes.
    assert issubclass(ConfigError, ValueError)


# ----------------------------------------------------------------------------- ranges

# r is the fractional order of the surface, 0 < r < 1 (the paper's gamma): 0 and 1 are the
# integer-order limits, outside the open interval the D^(r-1) integral is not fractional.
@pytest.mark.parametrize("r", [0, 1, 1.5, -0.2])
def test_fractional_order_outside_open_unit_interval(r):
    # The value is converted to float before the check, so the message shows float(r).
    _expect({"controller.fontsm_dob.r": [0.5, r]}, "controller.fontsm_dob.r", repr(float(r)),
            "in the open interval (0, 1)")


@pytest.mark.parametrize("beta", [0, 1, 1.2, -0.5])
def test_beta_outside_open_unit_interval(beta):
    _expect({"controller.fontsm.beta": [beta, 0.5]}, "controller.fontsm.beta", repr(float(beta)),
            "in the open interval (0, 1)")


@pytest.mark.parametrize("k", [0.0, -3.0])
def test_fractional_gain_k_must_be_positive(k):
    # k is 'pos' in the metadata: zero is rejected as well as negative values.
    _expect({"controller.fontsm_dob.k": [30.0, k]}, "controller.fontsm_dob.k", repr(k), "> 0")


@pytest.mark.parametrize("key", ["controller.dob.gain", "controller.pd_leso.omega_o",
                                 "controller.pd_leso.omega_c", "impedance.mass", "impedance.stiffness"])
def test_zero_positive_only_gains_rejected(key):
    _expect({key: [0.0, 1.0]}, key, "0.0", "> 0")


@pytest.mark.parametrize("key", ["controller.fontsm_dob.eta", "controller.fontsm_dob.h",
                                 "controller.fontsm.boundary_layer", "impedance.damping"])
def test_negative_nonneg_gains_rejected(key):
    _expect({key: [1.0, -0.5]}, key, "-0.5", ">= 0")


@pytest.mark.parametrize("key", ["controller.fontsm_dob.eta", "controller.fontsm_dob.h"])
def test_zero_allowed_for_nonneg_gains(key):
    # eta and h are 'nonneg': zero (no switching term / no proportional term) is legal.
    cfg = CFG.with_overrides({key: [0.0, 0.0]})
    group, leaf = key.rsplit(".", 1)
    obj = cfg
    for part in group.split("."):
        obj = getattr(obj, part)
    assert getattr(obj, leaf) == (0.0, 0.0)


def test_scalar_range_checked():
    _expect({"simulation.dt": -0.001}, "simulation.dt", "-0.001", "> 0")
    _expect({"simulation.substeps": 0}, "simulation.substeps", "0", "an integer >= 1")


def test_fractional_substeps_rejected():
    with pytest.raises(ConfigError, match=r"simulation\.substeps = 2\.5: must be an integer"):
        CFG.with_overrides({"simulation.substeps": 2.5})


def test_cross_check_frequency_band():
    with pytest.raises(ConfigError, match=r"disturbance\.frequency_max = 0\.1.*frequency_min = 0\.2"):
        CFG.with_overrides({"disturbance.frequency_min": 0.2, "disturbance.frequency_max": 0.1})


# ----------------------------------------------------------------------------- shapes, types

def test_three_values_for_a_two_vector():
    _expect({"controller.dob.gain": [1.0, 2.0, 3.0]}, "controller.dob.gain", "[1.0, 2.0, 3.0]",
            "must have 2 elements, got 3")


def test_two_values_for_a_three_vector():
    _expect({"arm.link_lengths": [0.12, 0.12]}, "arm.link_lengths", "[0.12, 0.12]",
            "must have 3 elements, got 2")


def test_unknown_controller_name():
    e = _expect({"controller.algorithm": "foo"}, "controller.algorithm", "'foo'", "must be one of")
    for name in CONTROLLERS:          # the message lists the allowed names
        assert name in str(e)


def test_unknown_case():
    e = _expect({"case": "case3"}, "case", "'case3'", "must be one of")
    for name in CASES:
        assert name in str(e)
    with pytest.raises(ConfigError, match="case3"):
        CFG.case_params("case3")


def test_unknown_choice_for_string_field():
    _expect({"controller.dob.form": "fancy"}, "controller.dob.form", "'fancy'", "auxiliary, paper")


def test_unknown_key_is_named(tmp_path):
    # A typo in a user file ('gian' for 'gain') must not be silently ignored.
    f = _write_params(tmp_path / "typo.yaml", {"controller": {"dob": {"gian": [100.0, 100.0]}}})
    with pytest.raises(ConfigError, match=r"unknown parameter controller\.dob\.gian") as ei:
        load_config(f)
    assert "gain" in str(ei.value)     # and the known keys of that group are listed


def test_unknown_top_level_key_is_named():
    tree = to_dict(CFG)
    tree["simulaton"] = {"dt": 0.001}
    with pytest.raises(ConfigError, match=r"unknown parameter simulaton\b"):
        from_dict(tree)


def test_missing_key_is_named():
    # No field has a Python default: removing a value from the YAML is an error.
    tree = to_dict(CFG)
    del tree["target"]["grasp_stiffness"]
    with pytest.raises(ConfigError, match=r"missing parameter target\.grasp_stiffness"):
        from_dict(tree)


@pytest.mark.parametrize("text,value", [(".nan", "nan"), (".inf", "inf"), ("-.inf", "-inf")])
def test_nan_and_inf_scalar_rejected(tmp_path, text, value):
    f = tmp_path / "bad.yaml"
    f.write_text(f"/**:\n  ros__parameters:\n    simulation:\n      dt: {text}\n")
    with pytest.raises(ConfigError) as ei:
        load_config(f)
    msg = str(ei.value)
    assert f"simulation.dt = {value}" in msg and "must be finite" in msg, msg


def test_nan_inside_array_rejected():
    with pytest.raises(ConfigError) as ei:
        CFG.with_overrides({"impedance.stiffness": [400.0, math.nan]})
    assert "impedance.stiffness = nan" in str(ei.value) and "finite" in str(ei.value)


def test_inf_for_any_range_field_rejected():
    # check 'any' still means finite.
    with pytest.raises(ConfigError, match=r"arm\.base_position = inf: must be finite"):
        CFG.with_overrides({"arm.base_position": [math.inf, 0.0]})


@pytest.mark.parametrize("key,value", [("simulation.dt", True), ("simulation.substeps", False),
                                       ("target.mass", True)])
def test_bool_for_a_number_rejected(key, value):
    # YAML 'true' is a bool, and bool is an int subclass in Python: it must not pass as 1.
    _expect({key: value}, key, repr(value), "must be a number")


def test_bool_inside_array_rejected():
    _expect({"controller.dob.gain": [True, 200.0]}, "controller.dob.gain", "True", "must be a number")


def test_string_for_a_list_rejected():
    # A string is a Sequence of characters: it must not be read as a list.
    _expect({"controller.dob.gain": "200"}, "controller.dob.gain", "'200'", "must be a list of 2 numbers")


def test_string_for_a_number_rejected():
    _expect({"simulation.dt": "0.001"}, "simulation.dt", "'0.001'", "must be a number")


def test_mapping_expected_for_a_group():
    with pytest.raises(ConfigError, match=r"simulation: expected a mapping"):
        CFG.with_overrides({"simulation": 5})


# ----------------------------------------------------------------------------- files

def test_missing_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="does not exist") as ei:
        load_config(missing)
    assert str(missing) in str(ei.value)


def test_malformed_yaml(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("/**:\n  ros__parameters:\n    simulation: {dt: 0.001\n   substeps: [\n")
    with pytest.raises(ConfigError, match="is not valid YAML") as ei:
        load_config(f)
    assert str(f) in str(ei.value)
    assert "\n" not in str(ei.value)          # one line, not a parser dump


def test_file_without_ros_parameters(tmp_path):
    f = tmp_path / "flat.yaml"
    f.write_text(yaml.safe_dump({"/**": {"simulation": {"dt": 0.002}}}))
    with pytest.raises(ConfigError, match=r"section '/\*\*' has no 'ros__parameters'"):
        load_config(f)


def test_file_with_a_list_at_top_level(tmp_path):
    f = tmp_path / "list.yaml"
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="top level must map node names"):
        read_params_file(f)


def test_empty_file_changes_nothing(tmp_path):
    f = tmp_path / "empty.yaml"
    f.write_text("")
    assert read_params_file(f) == {}
    assert load_config(f) == CFG


def test_unknown_profile():
    with pytest.raises(ConfigError, match="profile = 'fast'"):
        load_config(profile="fast")


# ----------------------------------------------------------------------------- shipped files

def _raw(path: Path) -> dict:
    return flatten(read_params_file(path).get("/**", {}))


def _assert_leaves_equal(got: dict, expected: dict) -> None:
    """Flattened trees equal: same keys; numbers compared as floats, lists element-wise."""
    assert set(got) == set(expected)
    for key, val in expected.items():
        if isinstance(val, list):
            assert list(got[key]) == [float(v) for v in val], key
        else:
            assert got[key] == val, key


@pytest.mark.parametrize("profile", ["tuned", "paper"])
def test_shipped_config_loads_with_profile(profile):
    # Expected: uam.yaml's leaves, each replaced by the profile's where it has one (key by
    # key, not group by group: a profile that sets only 'k' keeps the other gains).
    expected = _raw(config_dir() / "uam.yaml")
    expected.update(_raw(profile_path(profile)))
    _assert_leaves_equal(flatten(to_dict(load_config(profile=profile))), expected)


def test_paper_profile_has_table_2_gains():
    # Table 2 of the paper, as published (gamma there is r here).
    c = load_config(profile="paper").controller
    assert (c.pd_leso.omega_o, c.pd_leso.omega_c) == ((500.0, 500.0), (800.0, 800.0))
    f = c.fontsm
    assert (f.k, f.r, f.beta, f.eta, f.h) == ((800.0,) * 2, (0.5,) * 2, (0.5,) * 2, (1000.0,) * 2, (5000.0,) * 2)
    f = c.fontsm_dob
    assert (f.k, f.r, f.beta, f.eta, f.h) == ((1000.0,) * 2, (0.5,) * 2, (0.5,) * 2, (1000.0,) * 2, (5000.0,) * 2)
    assert c.dob.gain == (200.0, 200.0)


def test_profile_none_is_the_base_file():
    _assert_leaves_equal(flatten(to_dict(load_config(profile=None))), _raw(config_dir() / "uam.yaml"))


@pytest.mark.parametrize("profile", ["tuned", "paper"])
def test_to_dict_from_dict_round_trip(profile):
    cfg = load_config(profile=profile)
    tree = to_dict(cfg)
    assert from_dict(copy.deepcopy(tree)) == cfg
    assert to_dict(from_dict(tree)) == tree
    assert isinstance(from_dict(tree), Config)


def test_round_trip_through_a_params_file(tmp_path):
    # A full dump under /** loaded without any profile gives the same Config back.
    cfg = load_config(profile="paper")
    f = _write_params(tmp_path / "dump.yaml", to_dict(cfg))
    assert load_config(f, profile=None) == cfg


def test_with_overrides_equals_identity_when_empty():
    assert CFG.with_overrides({}) == CFG


# ----------------------------------------------------------------------------- layering

def test_user_file_overrides_one_key(tmp_path):
    new_gain = [123.0, 456.0]
    assert tuple(new_gain) != CFG.controller.dob.gain
    f = _write_params(tmp_path / "user.yaml", {"controller": {"dob": {"gain": new_gain}}})
    cfg = load_config(f)
    assert cfg.controller.dob.gain == tuple(new_gain)
    # Every other leaf unchanged (including the sibling 'form').
    want = flatten(to_dict(CFG))
    want["controller.dob.gain"] = new_gain
    assert flatten(to_dict(cfg)) == want


def test_user_file_dotted_keys(tmp_path):
    # ROS 2 params files may spell nested names with dots; they land in the same place.
    f = _write_params(tmp_path / "dotted.yaml", {"controller.dob.gain": [77.0, 88.0], "simulation.substeps": 8})
    cfg = load_config(f)
    assert cfg.controller.dob.gain == (77.0, 88.0)
    assert cfg.simulation.substeps == 8
    assert cfg.controller.dob.form == CFG.controller.dob.form


def test_later_file_wins(tmp_path):
    a = _write_params(tmp_path / "a.yaml", {"simulation": {"substeps": 8, "dt": 0.002}})
    b = _write_params(tmp_path / "b.yaml", {"simulation": {"substeps": 16}})
    cfg = load_config(a, b)
    assert cfg.simulation.substeps == 16       # from b
    assert cfg.simulation.dt == 0.002           # from a, untouched by b


def test_node_section_overrides_wildcard(tmp_path):
    # The node's own section is written first in the file: it must still win over /**, as in
    # rclcpp (wildcard applied first, then the node's name).
    f = tmp_path / "nodes.yaml"
    f.write_text(yaml.safe_dump({
        "observer": {"ros__parameters": {"controller": {"dob": {"gain": [300.0, 300.0]}}}},
        "/**": {"ros__parameters": {"controller": {"dob": {"gain": [100.0, 100.0]}},
                                    "simulation": {"substeps": 8}}},
    }, sort_keys=False))
    obs = load_config(f, node="observer")
    assert obs.controller.dob.gain == (300.0, 300.0)
    assert obs.simulation.substeps == 8                     # /** still applies to the node
    assert load_config(f, node="controller").controller.dob.gain == (100.0, 100.0)
    assert load_config(f).controller.dob.gain == (100.0, 100.0)


def test_overrides_argument_wins_over_files(tmp_path):
    f = _write_params(tmp_path / "user.yaml", {"simulation": {"substeps": 8}})
    cfg = load_config(f, overrides={"simulation.substeps": 2})
    assert cfg.simulation.substeps == 2


def test_bad_value_in_user_file_is_reported(tmp_path):
    f = _write_params(tmp_path / "user.yaml", {"controller": {"fontsm": {"r": [0.5, 1.0]}}})
    with pytest.raises(ConfigError, match=re.escape("controller.fontsm.r = 1.0: must be in the open interval (0, 1)")):
        load_config(f)


# ----------------------------------------------------------------------------- documentation

def test_describe_parameters_covers_every_leaf():
    rows = describe_parameters()
    names = [r[0] for r in rows]
    assert len(names) == len(set(names))                   # no duplicates
    assert set(names) == set(flatten(to_dict(CFG)))        # every leaf, nothing more
    for name, unit, desc in rows:
        assert (unit or desc).strip(), name
        assert desc.strip(), f"{name} has no description"
