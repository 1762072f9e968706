"""``pcnmpc schema``: the JSON Schemas describe every bundled file, and reject malformed ones as the
loaders do (checked with the independent ``jsonschema`` validator, not with pydantic itself)."""

import contextlib
import copy
import functools
import io
import json

import jsonschema
import pytest
import yaml

from pcnmpc import _core
from pcnmpc.apps.cli import main
from pcnmpc.config import load_platform, load_scenario
from pcnmpc.errors import ConfigError
from pcnmpc.experiments.sweep import load_sweep

from conftest import EXAMPLES, MODELS


def _kind_of(path):
    if path.parent == MODELS:
        return "platform"
    data = yaml.safe_load(path.read_text())
    return "sweep" if ("scenario" in data or "scenes" in data) else "scenario"


BUNDLED = sorted(MODELS.glob("*.yaml")) + sorted(EXAMPLES.glob("*.yaml"))


@functools.cache
def _emitted(kind):
    """What ``pcnmpc schema KIND`` prints, parsed, and checked to be a valid draft 2020-12 schema."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["schema", kind]) == 0
    schema = json.loads(out.getvalue())
    jsonschema.Draft202012Validator.check_schema(schema)
    return schema


def _errors(schema, data):
    return list(jsonschema.Draft202012Validator(schema).iter_errors(data))


def test_bundled_files_cover_every_kind():
    kinds = {_kind_of(p) for p in BUNDLED}
    assert kinds == {"platform", "scenario", "sweep"}


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_bundled_file_validates_against_its_schema(path):
    schema = _emitted(_kind_of(path))
    data = yaml.safe_load(path.read_text())
    assert _errors(schema, data) == []


QUAD = yaml.safe_load((MODELS / "quadrotor.yaml").read_text())
SCENARIO = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())
SCENARIO["platform"] = str(MODELS / "quadrotor.yaml")


def _with(base, path, value):
    d = copy.deepcopy(base)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


_DELETE = object()

# Malformed files: the schema rejects each, and so does the loader (the two agree).
MALFORMED = {
    "platform_unknown_field": ("platform", _with(QUAD, ["colour"], "red")),
    "platform_mass_string": ("platform", _with(QUAD, ["mass"], "heavy")),
    "platform_mass_negative": ("platform", _with(QUAD, ["mass"], -1.0)),
    "platform_spin_zero": ("platform", _with(QUAD, ["propellers", 0, "spin"], 0)),
    "platform_three_propellers": ("platform", _with(QUAD, ["propellers"], QUAD["propellers"][:3])),
    "platform_missing_thrust": ("platform", _with(QUAD, ["thrust"], _DELETE)),
    "platform_resolution_short": ("platform", _with(QUAD, ["camera", "resolution"], [640])),
    "platform_fov_above_pi": ("platform", _with(QUAD, ["camera", "fov_h"], 3.2)),
    "scenario_camera_mode": ("scenario", _with(SCENARIO, ["camera_mode"], "stereo")),
    "scenario_no_waypoints": ("scenario", _with(SCENARIO, ["reference", "waypoints"], [])),
    "scenario_nodes_fraction": ("scenario", _with(SCENARIO, ["controller", "nodes"], 2.5)),
    "scenario_unknown_weight": ("scenario", _with(SCENARIO, ["controller", "weights", "yaw"], 1)),
    "scenario_unknown_filter_setting": (
        "scenario",
        _with(SCENARIO, ["estimator_settings", "magic"], 1),
    ),
    "scenario_platform_number": ("scenario", _with(SCENARIO, ["platform"], 3)),
    "scenario_inline_platform_bad": ("scenario", _with(SCENARIO, ["platform"], {"name": "x"})),
    "platform_direction_and_tilt": (
        "platform",
        _with(QUAD, ["propellers", 1, "tilt_deg"], 10.0),
    ),
    "platform_neither_direction_nor_tilt": (
        "platform",
        _with(QUAD, ["propellers", 1, "direction"], _DELETE),
    ),
    "platform_camera_rpy_and_look": ("platform", _with(QUAD, ["camera", "rpy_deg"], [180, 0, -90])),
    "sweep_grid_and_variants": (
        "sweep",
        {"name": "s", "scenario": "fig2_upper", "grid": {"duration": [1.0]}, "variants": [{}]},
    ),
    "sweep_workers_zero": ("sweep", {"name": "s", "scenario": "fig2_upper", "workers": 0}),
    "sweep_seeds_string": ("sweep", {"name": "s", "scenario": "fig2_upper", "seeds": "many"}),
    "sweep_no_scenario": ("sweep", {"name": "s", "seeds": [0]}),
}


def _load(kind, data, tmp_path):
    if kind == "platform":
        return load_platform(data)
    if kind == "scenario":
        return load_scenario(data)
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(data))
    return load_sweep(p)


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_files_fail_the_schema_and_the_loader(case, tmp_path):
    kind, data = MALFORMED[case]
    assert _errors(_emitted(kind), data), f"{case}: the schema accepts it"
    with pytest.raises(ConfigError):
        _load(kind, data, tmp_path)


def test_the_schema_names_every_filter_setting_and_the_defaults_of_the_loader():
    schema = _emitted("scenario")
    est = schema["$defs"]["EstimatorSettingsSpec"]["properties"]
    fields = {n for n in dir(_core.EskfSettings()) if not n.startswith("_") and n != "validate"}
    assert fields | {"max_markers"} == set(est)
    assert est["gate_marker"]["default"] == pytest.approx(_core.EskfSettings().gate_marker)
    # The defaults the schema shows are those a minimal scenario gets.
    minimal = {k: SCENARIO[k] for k in ("name", "platform", "duration", "markers", "reference")}
    sc = load_scenario(minimal)
    ctrl = schema["$defs"]["ControllerSpec"]["properties"]
    assert sc.controller.nodes == ctrl["nodes"]["default"]
    assert sc.controller.horizon == ctrl["horizon"]["default"]
    assert (
        sc.controller.weights.vision
        == schema["$defs"]["WeightsSpec"]["properties"]["vision"]["default"]
    )
    assert sc.camera_mode == schema["properties"]["camera_mode"]["default"]


def test_schema_of_an_unknown_kind_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["schema", "robot"])
    assert exc.value.code == 2


@pytest.mark.parametrize(
    "kind, data, message",
    [
        (
            "platform",
            _with(QUAD, ["inertia"], [[0.015, 0, 0], [0, 0.015, "x"], [0, 0, 0.027]]),
            "<platform>: inertia[1][2]: expected a number, got a string",
        ),
        (
            "platform",
            _with(QUAD, ["inertia"], [0.015, 0.015]),
            "<platform>: inertia: expected a diagonal [Jxx, Jyy, Jzz] or a 3x3 list",
        ),
        (
            "scenario",
            _with(SCENARIO, ["controller", "weights", "velocity"], [1, -1, 1]),
            "<scenario>: controller.weights.velocity[1]: must be >= 0.0, got -1",
        ),
        (
            "scenario",
            _with(SCENARIO, ["platform"], {**QUAD, "mass": "heavy"}),
            "<scenario>: platform.mass: expected a number, got a string",
        ),
        (
            "scenario",
            _with(SCENARIO, ["platform"], {**QUAD, "thrust": {**QUAD["thrust"], "max": 2.0}}),
            "<scenario>: platform.thrust.max: hover infeasible",
        ),
    ],
)
def test_error_paths_through_unions_name_fields_only(kind, data, message, tmp_path):
    with pytest.raises(ConfigError) as exc:
        _load(kind, data, tmp_path)
    assert str(exc.value).startswith(message), str(exc.value)
