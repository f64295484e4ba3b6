"""Case-file loading and validation (pisph.case)."""

from __future__ import annotations

import dataclasses
import math
import pickle

import pytest
import tomllib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pisph import case as case_mod
from pisph.case import (
    GEOMETRY_TYPES,
    SCHEMA,
    Case,
    CaseError,
    case_from_dict,
    dump_case_toml,
    dumps_toml,
    load_case,
    schema_markdown,
)

# ------------------------------------------------------------------------------------------------- helpers

GEOMETRY_2D = {
    "tank": {"length": 1.0, "water_depth": 0.5},
    "dam_break": {"tank_length": 1.6, "tank_height": 0.8, "column_width": 0.4, "column_height": 0.3},
    "channel": {"length": 0.5, "height": 0.2},
    "open_channel": {"length": 0.3, "water_depth": 0.1},
    "flume": {"length": 1.0, "water_depth": 0.2, "mean_velocity": 0.2},
    "periodic_box": {"length": 1.0},
}
GEOMETRY_3D_EXTRA = {"tank": {"width": 0.4}, "dam_break": {"tank_width": 0.3}, "channel": {"width": 0.1},
                     "open_channel": {"width": 0.2}, "flume": {"width": 0.4}, "periodic_box": {}}


def minimal(gtype: str = "dam_break", dim: int = 2) -> dict:
    geo = {"type": gtype, **GEOMETRY_2D[gtype], **(GEOMETRY_3D_EXTRA[gtype] if dim == 3 else {})}
    return {"case": {"name": f"{gtype}_{dim}d", "dim": dim}, "geometry": geo,
            "discretisation": {"dx": 0.02}, "time": {"t_end": 1.0}}


def write(tmp_path, data_or_text, name: str = "case.toml"):
    p = tmp_path / name
    text = data_or_text if isinstance(data_or_text, str) else dumps_toml(data_or_text)
    p.write_text(text, encoding="utf-8")
    return p


def error(tmp_path, data_or_text, *, quick: bool = False, overrides=(), name: str = "case.toml") -> str:
    p = write(tmp_path, data_or_text, name)
    with pytest.raises(CaseError) as info:
        load_case(p, quick=quick, overrides=overrides)
    msg = str(info.value)
    assert msg.startswith(f"{p}: "), msg
    return msg


def with_(data: dict, section: str, **kv) -> dict:
    out = {s: dict(t) for s, t in data.items()}
    out.setdefault(section, {}).update(kv)
    return out


def without(data: dict, section: str, key: str | None = None) -> dict:
    out = {s: dict(t) for s, t in data.items()}
    if key is None:
        del out[section]
    else:
        del out[section][key]
    return out


# ---------------------------------------------------------------------------------------------- valid cases


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("gtype", list(GEOMETRY_TYPES))
def test_minimal_case_loads_with_defaults(tmp_path, gtype, dim):
    c = load_case(write(tmp_path, minimal(gtype, dim)))
    assert isinstance(c, Case)
    assert (c.name, c.dim, c.description) == (f"{gtype}_{dim}d", dim, "")
    assert c.geometry.type == gtype
    for k, v in GEOMETRY_2D[gtype].items():
        assert c.geometry.params[k] == v and isinstance(c.geometry.params[k], float)
    d = c.discretisation
    assert (d.dx, d.h_factor, d.wall_layers) == (0.02, 1.2, 3)
    assert c.h == pytest.approx(0.024) and d.h == c.h
    ph = c.physics
    assert (ph.rho0, ph.nu, ph.turbulence, ph.smagorinsky_cs) == (1000.0, 1e-6, "laminar", 0.15)
    assert ph.gravity == ((0.0, -9.81) if dim == 2 else (0.0, 0.0, -9.81))
    assert ph.body_force == (0.0,) * dim
    s = c.scheme
    assert (s.ppe_source, s.kernel_correction, s.free_surface, s.free_surface_threshold) == \
        ("hs_ecs", True, "density", 0.9)
    assert (s.dummy_pressure, s.position_update, s.shifting) == ("hydrostatic", "centred", "none")
    assert (s.shifting_coefficient, s.eta2_factor) == (2.0, 0.01)
    t = c.time
    assert (t.t_end, t.cfl, t.dt_max, t.dt_min) == (1.0, 0.2, math.inf, 1e-7)
    assert (t.viscous_number, t.force_number, t.velocity_scale) == (0.125, 0.25, 0.0)
    so = c.solver
    assert (so.ksp_type, so.pc_type, so.rtol, so.atol, so.max_it, so.petsc) == \
        ("gmres", "auto", 1e-6, 1e-9, 2000, ())
    o = c.output
    assert o.dir == f"runs/{gtype}_{dim}d"
    assert o.every == pytest.approx(0.05) and o.checkpoint_every == o.every
    assert o.fields == ("x", "u", "p", "rho", "kind", "gid")
    assert (o.probes, o.log_every) == ((), 20)
    # frozen, hashable, picklable
    assert hash(c) == hash(load_case(write(tmp_path, minimal(gtype, dim), "again.toml")))
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.time.cfl = 0.5  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(c)) == c
    # raw: merged, validated, defaults filled, no unset keys
    assert c.raw["time"]["cfl"] == 0.2 and c.raw["output"]["dir"] == o.dir
    assert set(c.raw) == {k for k, sec in SCHEMA.items() if not sec.optional}
    assert c.sediment is None  # an optional section left out: no sediment model
    assert None not in [v for t in c.raw.values() for v in t.values()]


def test_geometry_specific_defaults(tmp_path):
    tank = load_case(write(tmp_path, minimal("tank")))
    assert tank.geometry.params["height"] is None and "width" not in tank.geometry.params
    assert load_case(write(tmp_path, minimal("tank", 3))).geometry["width"] == 0.4
    box = load_case(write(tmp_path, minimal("periodic_box")))
    assert box.geometry.get("initial_velocity") == "taylor_green"
    assert box.geometry.get("velocity_amplitude") == 1.0
    db3 = load_case(write(tmp_path, minimal("dam_break", 3)))
    assert db3.geometry["tank_width"] == 0.3


def test_non_default_values_and_int_for_float(tmp_path):
    data = minimal("tank")
    data["geometry"]["height"] = 1
    data["discretisation"].update(dx=1, h_factor=2, wall_layers=6)
    data["physics"] = {"gravity": [0, -10], "body_force": [1, 0], "turbulence": "sps"}
    data["scheme"] = {"free_surface": "div_r", "kernel_correction": True}
    data["time"].update(dt_max=0.01, velocity_scale=2)
    data["solver"] = {"petsc": {"ksp_monitor": True, "pc_hypre_type": "boomeramg", "ksp_gmres_restart": 50,
                                "pc_hypre_boomeramg_strong_threshold": 0.7}}
    data["output"] = {"every": 0.1, "fields": ["x", "mass"], "probes": [[0.5, 0.1], [0, 0]], "dir": "out/x"}
    c = load_case(write(tmp_path, data))
    assert c.geometry["height"] == 1.0 and isinstance(c.geometry["height"], float)
    assert c.discretisation.dx == 1.0 and isinstance(c.discretisation.dx, float)
    assert c.physics.gravity == (0.0, -10.0) and c.physics.body_force == (1.0, 0.0)
    assert c.scheme.free_surface_threshold == 1.5  # div_r default in 2D
    assert c.time.dt_max == 0.01
    assert c.solver.petsc == (("ksp_monitor", "true"), ("pc_hypre_type", "boomeramg"),
                              ("ksp_gmres_restart", "50"), ("pc_hypre_boomeramg_strong_threshold", "0.7"))
    assert c.output.fields == ("x", "mass") and c.output.probes == ((0.5, 0.1), (0.0, 0.0))
    assert c.output.checkpoint_every == 0.1 and c.output.dir == "out/x"
    d3 = minimal("tank", 3)
    d3["scheme"] = {"free_surface": "div_r"}
    assert load_case(write(tmp_path, d3)).scheme.free_surface_threshold == 2.4


def test_inf_allowed_for_dt_max_only(tmp_path):
    assert load_case(write(tmp_path, with_(minimal(), "time", dt_max=math.inf))).time.dt_max == math.inf
    msg = error(tmp_path, with_(minimal(), "time", dt_max=-math.inf))
    assert "'time.dt_max'" in msg and "dt_max > 0 (inf allowed)" in msg
    msg = error(tmp_path, with_(minimal(), "time", cfl=math.inf))
    assert "key 'time.cfl' = inf is not a finite number; allowed: 0 < cfl <= 1" in msg


# ------------------------------------------------------------------------------------------------- errors


def test_out_of_range_message_exact(tmp_path):
    msg = error(tmp_path, with_(minimal(), "time", cfl=3.0), name="dam_break_2d.toml")
    expected = "key 'time.cfl' = 3.0 is out of range; allowed: 0 < cfl <= 1"
    assert msg == f"{tmp_path / 'dam_break_2d.toml'}: {expected}"


def test_unknown_key_suggests_closest(tmp_path):
    msg = error(tmp_path, with_(minimal(), "time", tend=2.0))
    assert "unknown key 'time.tend'" in msg
    assert "allowed keys in [time]: t_end, cfl, dt_max, dt_min" in msg
    assert "did you mean 't_end'?" in msg


def test_missing_required_key_message(tmp_path):
    msg = error(tmp_path, without(minimal(), "discretisation", "dx"))
    assert msg.endswith(": missing required key 'discretisation.dx' (float > 0, particle spacing in m)")
    assert "missing required key 'time.t_end'" in error(tmp_path, without(minimal(), "time"))
    assert "missing required key 'case.name'" in error(tmp_path, without(minimal(), "case", "name"))
    assert "missing required key 'geometry.type'" in error(tmp_path, without(minimal(), "geometry"))


def test_vector_length_must_match_dim(tmp_path):
    msg = error(tmp_path, with_(minimal(), "physics", gravity=[0, 0, -9.81]))
    assert msg.endswith(": key 'physics.gravity' must be a list of 2 floats (dim = 2), got [0, 0, -9.81]")
    msg = error(tmp_path, with_(minimal("tank", 3), "physics", body_force=[0, 1]))
    assert "key 'physics.body_force' must be a list of 3 floats (dim = 3), got [0, 1]" in msg
    msg = error(tmp_path, with_(minimal(), "physics", gravity=[0, math.nan]))
    assert "'physics.gravity'" in msg and "finite" in msg
    msg = error(tmp_path, with_(minimal(), "physics", gravity=[0, True]))
    assert "'physics.gravity' must be a list of 2 floats" in msg
    msg = error(tmp_path, with_(minimal(), "output", probes=[[0.1, 0.2], [0.3]]))
    assert "point [1] of key 'output.probes' must be a list of 2 floats (dim = 2), got [0.3]" in msg
    assert "'output.probes'" in error(tmp_path, with_(minimal(), "output", probes=0.5))


def test_malformed_toml_and_missing_file(tmp_path):
    msg = error(tmp_path, "[case]\nname = \n")
    assert ": not valid TOML: " in msg and "line 2" in msg
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[case]")
    with pytest.raises(CaseError, match="not valid TOML: not UTF-8"):
        load_case(tmp_path / "bin.toml")
    missing = tmp_path / "nope.toml"
    with pytest.raises(CaseError, match="nope.toml: case file not found"):
        load_case(missing)
    with pytest.raises(CaseError, match="is a directory"):
        load_case(tmp_path)


@pytest.mark.parametrize(
    ("section", "key", "value", "fragments"),
    [
        ("discretisation", "wall_layers", True, ["'discretisation.wall_layers' must be an int",
                                                 "3 <= wall_layers <= 6", "got true (a bool)"]),
        ("discretisation", "wall_layers", 3.0, ["must be an int", "got 3.0 (a float)"]),
        ("discretisation", "wall_layers", 7, ["'discretisation.wall_layers' = 7 is out of range",
                                              "allowed: 3 <= wall_layers <= 6"]),
        ("discretisation", "dx", True, ["'discretisation.dx' must be a float (dx > 0)", "(a bool)"]),
        ("discretisation", "dx", "0.1", ["'discretisation.dx' must be a float", 'got "0.1" (a string)']),
        ("discretisation", "dx", -0.1, ["'discretisation.dx' = -0.1 is out of range; allowed: dx > 0"]),
        ("discretisation", "dx", math.nan, ["'discretisation.dx' = nan is not a finite number"]),
        ("discretisation", "h_factor", 2.5, ["allowed: 1 <= h_factor <= 2"]),
        ("case", "dim", 4, ["'case.dim' = 4 is not allowed; allowed: one of 2, 3"]),
        ("case", "dim", 2.0, ["'case.dim' must be an int"]),
        ("case", "name", "dam break", ["'case.name' = \"dam break\" is not allowed", "[A-Za-z0-9_.-]+"]),
        ("case", "description", 3, ["'case.description' must be a string"]),
        ("geometry", "type", "tnak", ["'geometry.type' = \"tnak\" is not allowed",
                                      'one of "tank", "dam_break", "channel", "open_channel", "flume", '
                                      '"periodic_box"',
                                      "did you mean 'tank'?"]),
        ("geometry", "column_width", 2.0, ["'geometry.column_width' = 2.0 is out of range",
                                           "allowed: column_width < tank_length (tank_length = 1.6)"]),
        ("geometry", "column_height", 0.9, ["'geometry.column_height' = 0.9 is out of range",
                                            "column_height <= tank_height (tank_height = 0.8)"]),
        ("geometry", "length", 1.0, ["unknown key 'geometry.length'", "allowed for type 'dam_break': type, "
                                     "tank_length", "belongs to type 'tank'"]),
        ("geometry", "tank_width", 0.3, ["'geometry.tank_width' is only allowed when dim = 3",
                                         "(case.dim = 2)"]),
        ("physics", "turbulence", "les", ["'physics.turbulence' = \"les\" is not allowed",
                                          'allowed: one of "laminar", "sps"']),
        ("physics", "smagorinsky_cs", 0.0, ["allowed: 0 < smagorinsky_cs <= 0.5"]),
        ("physics", "nu", 0, ["'physics.nu' = 0.0 is out of range; allowed: nu > 0"]),
        ("scheme", "ppe_source", "hs-ecs", ['"density_invariant", "divergence_free", "hs", "hs_ecs"',
                                            "did you mean 'hs_ecs'?"]),
        ("scheme", "kernel_correction", 1, ["'scheme.kernel_correction' must be true or false, got 1"]),
        ("scheme", "free_surface_threshold", 1.0, ["allowed: 0 < free_surface_threshold < 1 "
                                                   '(free_surface = "density", dim = 2)']),
        ("scheme", "shifting_coefficient", 12.5, ["allowed: 0 < shifting_coefficient <= 10"]),
        ("scheme", "eta2_factor", 0.2, ["allowed: 0 < eta2_factor <= 0.1"]),
        ("time", "t_end", 0, ["'time.t_end' = 0.0 is out of range; allowed: t_end > 0"]),
        ("time", "dt_max", 1e-8, ["'time.dt_max' = 1e-08 is out of range",
                                  "allowed: dt_max > dt_min (dt_min = 1e-07)"]),
        ("time", "viscous_number", 0.6, ["allowed: 0 < viscous_number <= 0.5"]),
        ("time", "force_number", 1.5, ["allowed: 0 < force_number <= 1"]),
        ("time", "velocity_scale", -1, ["allowed: velocity_scale >= 0"]),
        ("solver", "rtol", 1.0, ["allowed: 0 < rtol < 1"]),
        ("solver", "atol", 0.0, ["allowed: atol > 0"]),
        ("solver", "max_it", 0, ["allowed: 1 <= max_it <= 100000"]),
        ("solver", "ksp_type", "", ["'solver.ksp_type' = \"\" is not allowed", "[A-Za-z0-9_]+"]),
        ("solver", "petsc", {"-ksp_monitor": True}, ["'solver.petsc'", "[A-Za-z0-9_]+"]),
        ("solver", "petsc", {"ppe_ksp_monitor": True}, ["without the ppe_ prefix"]),
        ("solver", "petsc", {"ksp_rtol": 1e-3}, ["set 'solver.rtol' instead"]),
        ("solver", "petsc", {"ksp_view": [1]}, ["'solver.petsc.ksp_view' must be a string, int, float "
                                                "or bool"]),
        ("solver", "petsc", "ksp_monitor", ["'solver.petsc' must be a table"]),
        ("output", "fields", ["u", "p"], ["'output.fields' = [\"u\", \"p\"] is not allowed",
                                          'fields must include "x"']),
        ("output", "fields", ["x", "velocity"], ["unknown entry \"velocity\"", '"parent_gid"']),
        ("output", "fields", ["x", "x"], ["lists \"x\" more than once"]),
        ("output", "every", 0.0, ["allowed: every > 0"]),
        ("output", "log_every", 0, ["allowed: log_every >= 1"]),
        ("output", "checkpoint_every", -1.0, ["allowed: checkpoint_every > 0"]),
        ("output", "dir", 5, ["'output.dir' must be a string"]),
    ],
)
def test_invalid_value_messages(tmp_path, section, key, value, fragments):
    msg = error(tmp_path, with_(minimal(), section, **{key: value}))
    for f in fragments:
        assert f in msg, (f, msg)


def test_dimension_dependent_geometry_keys(tmp_path):
    msg = error(tmp_path, with_(minimal("tank"), "geometry", width=0.3))
    assert "key 'geometry.width' is only allowed when dim = 3 (case.dim = 2)" in msg
    msg = error(tmp_path, without(minimal("channel", 3), "geometry", "width"))
    assert "missing required key 'geometry.width' (float > 0" in msg and "required when dim = 3" in msg
    msg = error(tmp_path, with_(minimal("tank"), "geometry", height=0.4))
    assert "'geometry.height' = 0.4 is out of range; allowed: height >= water_depth (water_depth = 0.5)" \
        in msg
    msg = error(tmp_path, with_(minimal("periodic_box"), "geometry", initial_velocity="vortex"))
    assert 'allowed: one of "taylor_green", "rest"' in msg
    msg = error(tmp_path, with_(minimal("periodic_box"), "geometry", velocity_amplitude=-1))
    assert "allowed: velocity_amplitude >= 0" in msg


def test_div_r_threshold_must_be_below_dim(tmp_path):
    data = with_(minimal(), "scheme", free_surface="div_r", free_surface_threshold=2.5)
    msg = error(tmp_path, data)
    assert "allowed: 0 < free_surface_threshold < 2 (free_surface = \"div_r\", dim = 2)" in msg
    data3 = with_(minimal("tank", 3), "scheme", free_surface="div_r", free_surface_threshold=2.5)
    assert load_case(write(tmp_path, data3)).scheme.free_surface_threshold == 2.5


def test_unknown_and_malformed_sections(tmp_path):
    msg = error(tmp_path, {**minimal(), "tme": {"t_end": 1.0}})
    assert "unknown section [tme]" in msg and "did you mean 'time'?" in msg
    msg = error(tmp_path, "time = 3\n")
    assert "key 'time' must be a table ([time] section), got 3" in msg


# ------------------------------------------------------------------------------------------- quick / CLI


def quick_case() -> dict:
    data = minimal()
    data["quick"] = {"discretisation.dx": 0.05, "time.t_end": 0.2}
    return data


def test_quick_overrides_apply_only_with_quick(tmp_path):
    p = write(tmp_path, quick_case())
    full, quick = load_case(p), load_case(p, quick=True)
    assert (full.discretisation.dx, full.time.t_end) == (0.02, 1.0)
    assert (quick.discretisation.dx, quick.time.t_end) == (0.05, 0.2)
    assert quick.output.every == pytest.approx(0.01)  # derived default follows the quick t_end
    assert "quick" not in quick.raw


def test_quick_table_forms(tmp_path):
    text = dumps_toml(minimal()) + (
        '[quick]\ntime.t_end = 0.3\n"output.fields" = ["x"]\n[quick.solver]\nmax_it = 5\n')
    c = load_case(write(tmp_path, text), quick=True)
    assert (c.time.t_end, c.output.fields, c.solver.max_it) == (0.3, ("x",), 5)


def test_quick_keys_are_validated_even_without_quick(tmp_path):
    data = minimal()
    data["quick"] = {"time.tend": 0.2}
    for q in (False, True):
        msg = error(tmp_path, data, quick=q)
        assert "unknown key 'time.tend' (from [quick] entry 'time.tend')" in msg
        assert "did you mean 't_end'" in msg
    data["quick"] = {"geometry.length": 1.0}
    assert "allowed for type 'dam_break'" in error(tmp_path, data)
    data["quick"] = {"dx": 1.0}
    assert "'dx' must name a key as section.key" in error(tmp_path, data)
    data["quick"] = {"time.cfl": 5.0}
    load_case(write(tmp_path, data))  # values are checked when applied
    msg = error(tmp_path, data, quick=True)
    assert "key 'time.cfl' = 5.0 (from [quick] entry 'time.cfl') is out of range; allowed: 0 < cfl <= 1" \
        in msg
    assert "must be a table" in error(tmp_path, dumps_toml(minimal()).replace("[case]", "quick = 1\n[case]"))


def test_cli_overrides_apply_after_quick(tmp_path):
    p = write(tmp_path, quick_case())
    c = load_case(p, quick=True, overrides=["time.t_end=0.5", "scheme.shifting=fickian",
                                            "output.fields=['x','p']", "solver.petsc.ksp_monitor=true",
                                            "physics.gravity = [0, -1]"])
    assert (c.time.t_end, c.discretisation.dx) == (0.5, 0.05)
    assert c.scheme.shifting == "fickian"  # bare string fallback
    assert c.output.fields == ("x", "p")
    assert c.solver.petsc == (("ksp_monitor", "true"),)
    assert c.physics.gravity == (0.0, -1.0)


def test_derived_defaults_follow_overrides(tmp_path):
    data = minimal("tank")
    c = load_case(write(tmp_path, data), overrides=["geometry.water_depth=0.25", "case.name=other"])
    assert c.geometry["water_depth"] == 0.25 and c.output.dir == "runs/other"


def test_cli_overrides_are_validated(tmp_path):
    p = write(tmp_path, minimal())
    msg = error(tmp_path, minimal(), overrides=["time.tend=1"])
    assert "unknown key 'time.tend' (from command-line override 'time.tend=1')" in msg
    assert "allowed keys in [time]: t_end" in msg and "did you mean 't_end'" in msg
    with pytest.raises(CaseError, match=r"key 'time.cfl' = 3.0 \(from command-line override 'time.cfl=3'\) "
                                        r"is out of range; allowed: 0 < cfl <= 1"):
        load_case(p, overrides=["time.cfl=3"])
    with pytest.raises(CaseError,
                       match=r"'time.cfl' \(from command-line override 'time.cfl=fast'\) must be a float"):
        load_case(p, overrides=["time.cfl=fast"])
    with pytest.raises(CaseError, match=r"unknown section \[tme\] in command-line override"):
        load_case(p, overrides=["tme.t_end=1"])
    with pytest.raises(CaseError, match="must look like section.key=value"):
        load_case(p, overrides=["time.t_end"])
    with pytest.raises(CaseError, match="must name a key as section.key"):
        load_case(p, overrides=["time=1"])
    with pytest.raises(CaseError, match="is not a table"):
        load_case(p, overrides=["time.cfl.x=1"])
    with pytest.raises(CaseError, match="allowed for type 'dam_break'"):
        load_case(p, overrides=["geometry.width=1"])
    with pytest.raises(CaseError, match=r"missing required key 'geometry.tank_width'"):
        load_case(p, overrides=["case.dim=3"])
    c3 = load_case(p, overrides=["case.dim=3", "geometry.tank_width=0.2"])
    assert c3.dim == 3 and c3.physics.gravity == (0.0, 0.0, -9.81)
    with pytest.raises(CaseError, match=r"'physics.gravity' \(from command-line override .*\) must be a list "
                                        r"of 3 floats \(dim = 3\)"):
        load_case(p, overrides=["case.dim=3", "geometry.tank_width=0.2", "physics.gravity=[0,-9.81]"])


def test_case_from_dict(tmp_path):
    c = case_from_dict(minimal(), overrides=["time.t_end=2"])
    assert c.time.t_end == 2.0 and c.output.every == 0.1
    with pytest.raises(CaseError, match=r"^<dict>: missing required key 'time.t_end'"):
        case_from_dict(without(minimal(), "time"))
    assert c == load_case(write(tmp_path, minimal()), overrides=["time.t_end=2"])


# ------------------------------------------------------------------------------------------- round trip


def rich_case() -> dict:
    data = minimal("tank", 3)
    data["case"]["description"] = 'A "tank"\twith\nnewlines, \\ backslashes, unicode \u00e9\u4e2d and \x7f'
    data["geometry"]["height"] = 0.9
    data["physics"] = {"gravity": [0.1, 0, -9.81], "body_force": [1e-3, 2.5e10, 0], "turbulence": "sps"}
    data["scheme"] = {"free_surface": "div_r", "shifting": "fickian", "kernel_correction": True}
    data["time"].update(dt_max=math.inf, dt_min=1e-12, velocity_scale=0.1)
    data["solver"] = {"petsc": {"ksp_monitor": True, "x": 1e-300, "y": "a b", "z": -3}}
    data["output"] = {"probes": [[0.1, 0.2, 0.3]], "fields": ["x", "normal", "parent_gid"], "dir": "r/ü"}
    return data


@pytest.mark.parametrize("data", [minimal(g, d) for g in GEOMETRY_TYPES for d in (2, 3)] + [rich_case()])
def test_dump_load_round_trip(tmp_path, data):
    c1 = load_case(write(tmp_path, data, "a.toml"))
    text = dump_case_toml(c1)
    c2 = load_case(write(tmp_path, text, "b.toml"))
    assert c2 == c1 and hash(c2) == hash(c1) and c2.raw == c1.raw
    assert dump_case_toml(c2).splitlines()[1:] == text.splitlines()[1:]


def test_round_trip_of_quick_case(tmp_path):
    c1 = load_case(write(tmp_path, quick_case(), "a.toml"), quick=True, overrides=["time.cfl=0.5"])
    c2 = load_case(write(tmp_path, dump_case_toml(c1), "b.toml"))
    assert c1 == c2 and c2.time.cfl == 0.5 and c2.discretisation.dx == 0.05


# ------------------------------------------------------------------------------------------- schema as data


def test_dataclass_fields_match_schema():
    for sname, cls in case_mod._SECTION_CLASSES.items():
        assert [f.name for f in dataclasses.fields(cls)] == SCHEMA[sname].names, sname


def test_output_fields_exist_in_particle_state():
    from pisph.state import FIELDS

    assert set(SCHEMA["output"].key("fields").choices) <= set(FIELDS)


def test_schema_markdown_lists_every_key():
    md = schema_markdown()
    for sname, spec in SCHEMA.items():
        assert f"## [{sname}]" in md
        for k in spec.keys:
            assert f"| `{k.name}` |" in md
    for gname, gspec in GEOMETRY_TYPES.items():
        assert f'### type = "{gname}"' in md
        for k in gspec.keys:
            assert f"| `{k.name}` |" in md
    assert "0 < cfl <= 1" in md and "column_width < tank_length" in md


# ------------------------------------------------------------------------------------------- fuzzing

_ALL_KEYS = sorted({k.name for s in [*SCHEMA.values(), *GEOMETRY_TYPES.values()] for k in s.keys})
_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["tank", "dam_break", "channel", "open_channel", "periodic_box", "div_r", "density",
                     "sps", "x", "fickian"]),
    st.sampled_from([0, 1, 2, 3, -1, 0.0, 0.5, 1e-9, 1e300, -0.0]),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=8,
)
_sections = st.sampled_from([*SCHEMA, "quick", "extra"])
_keys = st.one_of(st.sampled_from(_ALL_KEYS), st.text(max_size=10), st.sampled_from(["time.t_end",
                                                                                    "discretisation.dx"]))
_VALID = sorted({(s, k.name) for s, spec in SCHEMA.items() for k in spec.keys}
                | {("geometry", k.name) for spec in GEOMETRY_TYPES.values() for k in spec.keys})
_mutation = st.one_of(
    st.tuples(st.just("set"), _sections, _keys, _values),
    st.tuples(st.just("set"), st.sampled_from(_VALID), _values).map(lambda t: (t[0], *t[1], t[2])),
    st.tuples(st.just("set"), st.sampled_from(_VALID), _scalars).map(lambda t: (t[0], *t[1], t[2])),
    st.tuples(st.just("del"), _sections, _keys, st.none()),
    st.tuples(st.just("drop"), _sections, st.none(), st.none()),
    st.tuples(st.just("replace"), _sections, st.none(), _scalars),
)
_bases = st.sampled_from([minimal(g, d) for g in GEOMETRY_TYPES for d in (2, 3)]
                         + [rich_case(), quick_case()])


def _mutate(base: dict, mutations) -> dict:
    data = {s: dict(t) for s, t in base.items()}
    for op, section, key, value in mutations:
        if op == "set":
            if not isinstance(data.get(section, {}), dict):
                data[section] = {}
            data.setdefault(section, {})[key] = value
        elif op == "del" and isinstance(data.get(section), dict):
            data[section].pop(key, None)
        elif op == "drop":
            data.pop(section, None)
        elif op == "replace":
            data[section] = value
    return data


_override = st.tuples(
    st.one_of(st.sampled_from([f"{s}.{k}" for s, k in _VALID]),
              st.sampled_from([f"{s}.{k}" for s in SCHEMA for k in _ALL_KEYS]
                              + ["x", "solver.petsc.a", "a.b.c"])),
    st.one_of(st.text(max_size=10), _scalars.map(lambda v: dumps_toml({"v": v})[4:-1])),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(base=_bases, mutations=st.lists(_mutation, min_size=1, max_size=4), quick=st.booleans(),
       overrides=st.lists(_override, max_size=2))
def test_fuzz_only_case_errors(tmp_path, base, mutations, quick, overrides):
    data = _mutate(base, mutations)
    text = dumps_toml(data)
    tomllib.loads(text)  # the writer produces valid TOML
    p = tmp_path / "fuzz.toml"
    p.write_text(text, encoding="utf-8")
    try:
        c = load_case(p, quick=quick, overrides=[f"{k}={v}" for k, v in overrides])
    except CaseError as e:
        assert str(e).startswith(f"{p}: ")
        return
    assert isinstance(c, Case)
    hash(c)
    assert load_case(write(tmp_path, dump_case_toml(c), "fuzz_dump.toml")) == c


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.integers(min_value=0, max_value=10_000), junk=st.text(max_size=5), cut=st.integers(0, 5))
def test_fuzz_text_corruption(tmp_path, pos, junk, cut):
    text = dumps_toml(rich_case())
    pos %= len(text)
    p = tmp_path / "corrupt.toml"
    p.write_text(text[:pos] + junk + text[pos + cut:], encoding="utf-8")
    try:
        load_case(p)
    except CaseError as e:
        assert str(e).startswith(f"{p}: ")


def test_docs_case_reference_is_current():
    """docs/case-reference.md is generated from the schema; regenerate it when a key changes:
    .venv/bin/python -m pisph.case > docs/case-reference.md"""
    from pathlib import Path

    from pisph.case import REFERENCE_HEADER

    doc = Path(__file__).resolve().parents[2] / "docs" / "case-reference.md"
    assert doc.read_text() == REFERENCE_HEADER + schema_markdown()


def _sediment_case(tmp_path, **sed):
    data = {"case": {"name": "s", "dim": 2},
            "geometry": {"type": "flume", "length": 1.0, "water_depth": 0.2, "mean_velocity": 0.2,
                         "cylinder_x": 0.5, "erodible_radius": 0.2},
            "discretisation": {"dx": 0.02}, "time": {"t_end": 1.0}, "sediment": {"bed_depth": 0.1, **sed}}
    return case_from_dict(data, source=str(tmp_path / "s.toml"))


def test_sediment_section_defaults_and_errors(tmp_path):
    """[sediment] fills the paper's values; the wrong geometry, both thresholds, or a bad choice each give
    one message naming the key and what is allowed."""
    s = _sediment_case(tmp_path).sediment
    assert (s.d50, s.grain_density, s.repose_angle, s.lift_drag_ratio) == (8e-5, 2650.0, 35.0, 0.85)
    assert (s.critical_stress, s.shields_fit) == (None, "none")
    assert (s.slope_correction, s.bed_shear) == ("dey", "eq23")
    assert (s.concentration, s.bed_layer_thickness, s.twp_velocity) == (0.30, 0.005, "zero")
    with pytest.raises(CaseError, match=r"sediment\.bed_shear.*\"eq23\", \"log_law\""):
        _sediment_case(tmp_path, bed_shear="wall")
    with pytest.raises(CaseError, match="either critical_stress or shields_fit"):
        _sediment_case(tmp_path, critical_stress=0.2, shields_fit="guo")
    with pytest.raises(CaseError, match=r"sediment\.repose_angle"):
        _sediment_case(tmp_path, repose_angle=75.0)
    data = {"case": {"name": "s", "dim": 2}, "geometry": {"type": "tank", "length": 1.0, "water_depth": 0.5},
            "discretisation": {"dx": 0.02}, "time": {"t_end": 1.0}, "sediment": {"bed_depth": 0.1}}
    with pytest.raises(CaseError, match=r"sediment\.bed_depth.*geometry.type = 'flume'"):
        case_from_dict(data, source="x.toml")
