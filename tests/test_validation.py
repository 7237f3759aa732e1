"""Validation where the settings records are built: a constructor, ``dataclasses.replace``,
``with_`` and the parameter file's loader refuse the same out-of-range value with the same
one-line message (the loader's names the file first); a value at an inclusive bound is
accepted by all of them."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from spinectl import cli
from spinectl.config import show
from spinectl.errors import ConfigError
from spinectl.params import ControlSettings, MPCSettings, data_path, load_params

P = load_params()

#: (table, field, a value outside the range, the bound as the message gives it, a value
#: at an inclusive bound or None where the bound is exclusive).
CASES = [
    ("mechanics", "gravity_mps2", -9.81, ">= 0", 0.0),
    ("mechanics", "module_mass_kg", 0.0, "> 0", None),
    ("load", "mass_kg", -0.1, ">= 0", 0.0),
    ("electrical", "current_limit_A", -1.0, "> 0", None),
    ("timing", "plant_dt_s", 0.0, "> 0", None),
    ("control", "current_noise_A", -0.01, ">= 0", 0.0),
    ("control", "sensor_seed", -1, ">= 0", 0),
    ("gains", "grid_points", 2, ">= 3", 3),
    ("gains", "check_refine", 9, "<= 8", 8),
    ("gains", "check_load_factor", 3.5, ">= 1 and <= 3", 3.0),
    ("gains", "derivative_filter_s", 2.0, "> 0 and <= 1", 1.0),
    ("gains", "backoff", 1.0, "> 0 and < 1", None),
    ("gains", "grid_span", [0.8, 1.5], "> 0 and < 1", None),
    ("mpc", "horizon", 1, ">= 2", 2),
    ("mpc", "threads", 65, ">= 1 and <= 64", 64),
    ("mpc", "flux_cap_fraction", 1.0, "> 0 and < 1", None),
    ("mpc", "qp_solver", "cplex", "'hpipm-ocp', 'hpipm', 'osqp', 'qrqp'", None),
]
IDS = [f"{sec}.{key}" for sec, key, *_ in CASES]


def spine_file(tmp_path, section: str, key: str, value):
    """The shipped spine with ``key`` of ``[section]`` set to ``value`` (added if absent)."""
    lines = data_path("spine_p1.toml").read_text().splitlines()
    start = lines.index(f"[{section}]")
    end = next((k for k in range(start + 1, len(lines)) if lines[k].startswith("[")),
               len(lines))
    line = f"{key} = {show(value)}"
    at = [k for k in range(start + 1, end) if re.match(rf"{key}\s*=", lines[k])]
    if at:
        lines[at[0]] = line
    else:
        lines.insert(start + 1, line)
    f = tmp_path / "spine.toml"
    f.write_text("\n".join(lines) + "\n")
    return f


def refused(build) -> str:
    with pytest.raises(ConfigError) as e:
        build()
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def build(section: str, key: str, value):
    """The table's record of the shipped spine with ``key`` set, by its constructor."""
    rec = getattr(P, section)
    kw = {f.name: getattr(rec, f.name) for f in dataclasses.fields(rec)}
    return type(rec)(**{**kw, key: value})


@pytest.mark.parametrize("section, key, bad, bound, _", CASES, ids=IDS)
def test_constructor_replace_and_loader_refuse_with_one_message(tmp_path, section, key, bad,
                                                                bound, _):
    msg = refused(lambda: build(section, key, bad))
    assert msg.startswith(f"field '{section}.{key}': ")
    assert show(bad) in msg and bound in msg
    rec = getattr(P, section)
    assert refused(lambda: dataclasses.replace(rec, **{key: bad})) == msg
    f = spine_file(tmp_path, section, key, bad)
    assert refused(lambda: load_params(f)) == f"{f}: {msg}"


@pytest.mark.parametrize("section, key, bad, bound, _", CASES, ids=IDS)
def test_with_refuses_with_the_same_message(section, key, bad, bound, _):
    """``GainTargets.with_`` as the constructor; the spine's ``with_`` and the NMPC's
    keyword arguments name where the value came from first, as the loader names its file."""
    msg = refused(lambda: build(section, key, bad))
    if section == "gains":
        assert refused(lambda: P.gains.with_(**{key: bad})) == msg
    elif section == "mpc":
        assert refused(lambda: MPCSettings.from_params(P, **{key: bad})) == \
            f"NMPC keyword arguments: {msg}"
    elif section != "control":
        assert refused(lambda: P.with_(**{key: bad})) == f"parameters: {msg}"


@pytest.mark.parametrize("section, key, value",
                         [(s, k, at) for s, k, _, _, at in CASES if at is not None],
                         ids=[i for i, c in zip(IDS, CASES, strict=True) if c[4] is not None])
def test_a_value_at_the_bound_is_accepted(tmp_path, section, key, value):
    assert getattr(build(section, key, value), key) == value
    assert getattr(dataclasses.replace(getattr(P, section), **{key: value}), key) == value
    loaded = load_params(spine_file(tmp_path, section, key, value))
    assert getattr(getattr(loaded, section), key) == value
    if section == "gains":
        assert getattr(P.gains.with_(**{key: value}), key) == value


def test_a_grid_span_per_load_is_checked_where_the_targets_are_built(tmp_path):
    msg = refused(lambda: P.gains.with_(loads_kg=(0.0, 0.2, 0.458), grid_span=(0.8, 0.7)))
    assert msg == ("field 'gains.grid_span': expected one number or 3 (one per load of "
                   "loads_kg), got [0.8, 0.7]")
    f = spine_file(tmp_path, "gains", "grid_span", [0.8, 0.7, 0.6])
    assert refused(lambda: load_params(f)) == (
        f"{f}: field 'gains.grid_span': expected one number or 2 (one per load of loads_kg), "
        "got [0.8, 0.7, 0.6]")
    assert P.gains.with_(grid_span=(0.8, 0.7)).span(0.458) == pytest.approx(0.7)


def test_numpy_values_are_checked_as_their_numbers():
    g = P.gains
    assert g.with_(grid_points=np.int64(5)).grid_points == 5
    assert g.with_(outer_crossover_radps=np.full(P.n, 8.0)).outer_crossover_radps == (8.0,) * 5
    assert refused(lambda: g.with_(backoff=np.float64(1.0))) == \
        refused(lambda: g.with_(backoff=1.0))
    assert "element 2 of [1.0, -2.0]" in refused(
        lambda: dataclasses.replace(g, loads_kg=np.array([1.0, -2.0])))


def test_the_shipped_values_and_the_defaults_pass_the_checks():
    """The checks refuse no value of the shipped spine nor any default (they run on both)."""
    for section in ("mechanics", "load", "electrical", "geometry", "timing", "control",
                    "gains", "mpc"):
        rec = getattr(P, section)
        assert dataclasses.replace(rec) == rec
    assert ControlSettings().sensor_seed == 0 and MPCSettings().horizon == 20


def test_cli_names_the_option_that_set_a_refused_field(tmp_path, capsys):
    out = tmp_path / "g"
    assert cli.main(["gains", "--phase-margin", "90", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("spinectl gains: error: --phase-margin: expected a number > 0 and < 90, "
                   "got 90.0")
    assert not out.exists()
