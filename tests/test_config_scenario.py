"""Scenario files: the paper's cases load; malformed ones give one clear message (API and CLI)."""

import copy

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pcnmpc.apps.cli import main
from pcnmpc.config import load_platform, load_scenario
from pcnmpc.errors import ConfigError

from conftest import EXAMPLES, MODELS

PAPER_CASES = ["fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor"]
BASE = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())
BASE["platform"] = str(MODELS / "quadrotor.yaml")


@pytest.mark.parametrize("name", [*PAPER_CASES, "demo"])
def test_example_scenarios_load(name):
    sc = load_scenario(EXAMPLES / f"{name}.yaml")
    assert sc.name == name
    assert len(sc.markers.items) >= sc.controller.min_visible


def at(d, path):
    for k in path[:-1]:
        d = d[k]
    return d, path[-1]


def setv(path, value):
    def fn(d):
        node, k = at(d, path)
        node[k] = value

    return fn


def delv(path):
    def fn(d):
        node, k = at(d, path)
        del node[k]

    return fn


CASES = {
    "unknown_top_field": (setv(["colour"], 1), "colour", "unknown field"),
    "unknown_controller_field": (
        setv(["controller", "gain"], 1),
        "controller.gain",
        "unknown field",
    ),
    "unknown_weight": (
        setv(["controller", "weights", "yaw"], 1),
        "controller.weights.yaw",
        "unknown field",
    ),
    "missing_platform": (delv(["platform"]), "platform", "missing required field"),
    "platform_file_missing": (setv(["platform"], "nowhere.yaml"), "platform", "not found"),
    "platform_wrong_type": (setv(["platform"], 3), "platform", "expected a path or a mapping"),
    "missing_markers": (delv(["markers"]), "markers", "missing required field"),
    "duplicate_marker_ids": (
        setv(["markers", "items", 1, "id"], 0),
        "markers.items[1].id",
        "duplicate",
    ),
    "negative_marker_size": (setv(["markers", "size"], -0.2), "markers.size", "> 0"),
    "zero_marker_size": (setv(["markers", "size"], 0), "markers.size", "> 0"),
    "marker_id_out_of_family": (
        setv(["markers", "items", 0, "id"], 600),
        "markers.items[0].id",
        "<= 586",
    ),
    "marker_position_short": (
        setv(["markers", "items", 2, "position"], [1, 2]),
        "markers.items[2].position",
        "3 numbers",
    ),
    "marker_position_string": (
        setv(["markers", "items", 2, "position"], "here"),
        "markers.items[2].position",
        "list",
    ),
    "unknown_family": (setv(["markers", "family"], "aruco4x4"), "markers.family", "must be one of"),
    "empty_waypoints": (
        setv(["reference", "waypoints"], []),
        "reference.waypoints",
        "must not be empty",
    ),
    "times_not_increasing": (
        setv(["reference", "waypoints", 1, "t"], 0.0),
        "reference.waypoints[1].t",
        "increase",
    ),
    "negative_time": (
        setv(["reference", "waypoints", 0, "t"], -1.0),
        "reference.waypoints[0].t",
        ">= 0",
    ),
    "min_visible_too_large": (
        setv(["controller", "min_visible"], 7),
        "controller.min_visible",
        "larger than the number of markers",
    ),
    "max_below_min": (
        setv(["controller", "max_visible"], 1),
        "controller.max_visible",
        ">= min_visible",
    ),
    "negative_duration": (setv(["duration"], -3), "duration", "> 0"),
    "duration_string": (setv(["duration"], "10 s"), "duration", "expected a number"),
    "bad_camera_mode": (setv(["camera_mode"], "stereo"), "camera_mode", "must be one of"),
    "bad_estimator": (setv(["estimator"], "mocap"), "estimator", "must be one of"),
    "perception_not_bool": (
        setv(["controller", "perception"], "yes"),
        "controller.perception",
        "true or false",
    ),
    "negative_weight": (
        setv(["controller", "weights", "vision"], -1),
        "controller.weights.vision",
        ">= 0",
    ),
    "weight_vector_length": (
        setv(["controller", "weights", "position"], [1, 2]),
        "controller.weights.position",
        "3 numbers",
    ),
    "nodes_fractional": (setv(["controller", "nodes"], 2.5), "controller.nodes", "integer"),
    "rate_zero": (setv(["controller", "rate"], 0), "controller.rate", "> 0"),
    "dropout_reversed": (
        setv(["faults"], {"camera_dropout": [[4.0, 3.0]]}),
        "faults.camera_dropout[0]",
        "start < end",
    ),
    "probability_above_one": (
        setv(["faults"], {"false_detections": 1.5}),
        "faults.false_detections",
        "<= 1.0",
    ),
    "unknown_fault": (setv(["faults"], {"meteor": 0.1}), "faults.meteor", "unknown field"),
    "capacity_zero": (
        setv(["estimator_settings", "max_markers"], 0),
        "estimator_settings.max_markers",
        ">= 1",
    ),
    "unknown_filter_setting": (
        setv(["estimator_settings", "magic"], 1),
        "estimator_settings.magic",
        "unknown field",
    ),
    "filter_setting_wrong_type": (
        setv(["estimator_settings", "gate_marker"], "big"),
        "estimator_settings.gate_marker",
        "number",
    ),
    "unknown_count_model": (
        setv(["controller", "count_model"], "vote"),
        "controller.count_model",
        "must be one of",
    ),
    "negative_count_swing": (
        setv(["controller", "count_swing"], -0.5),
        "controller.count_swing",
        ">= 0",
    ),
    "seed_negative": (setv(["seed"], -1), "seed", ">= 0"),
    "initial_yaw_string": (
        setv(["initial"], {"yaw_deg": "north"}),
        "initial.yaw_deg",
        "expected a number",
    ),
    "inline_platform_bad": (setv(["platform"], {"name": "x"}), "mass", "missing required field"),
}


def write_case(tmp_path, case):
    fn, _, _ = CASES[case]
    d = copy.deepcopy(BASE)
    fn(d)
    path = tmp_path / f"{case}.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_scenario_api(case, tmp_path):
    path = write_case(tmp_path, case)
    _, field, words = CASES[case]
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert str(path) in msg and f"{field}: " in msg and words in msg, msg


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_scenario_cli(case, tmp_path, capsys):
    path = write_case(tmp_path, case)
    _, field, words = CASES[case]
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and words in err[0] and "Traceback" not in err[0]


def test_relative_platform_path_is_resolved_against_the_scenario_file(tmp_path):
    d = copy.deepcopy(BASE)
    (tmp_path / "sub").mkdir()
    (tmp_path / "plat.yaml").write_text((MODELS / "quadrotor.yaml").read_text())
    d["platform"] = "../plat.yaml"
    p = tmp_path / "sub" / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    assert load_scenario(p).platform.name == "quadrotor"


def test_perception_off_allows_fewer_markers():
    d = copy.deepcopy(BASE)
    d["controller"]["perception"] = False
    d["controller"]["min_visible"] = 10
    assert load_scenario(d).controller.min_visible == 10


# Property-based: whatever a user writes, the loaders raise ConfigError or succeed, nothing else.
yaml_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=8),
)


def _containers(children):
    return st.one_of(
        st.lists(children, max_size=4), st.dictionaries(st.text(max_size=8), children, max_size=4)
    )


yaml_values = st.recursive(yaml_scalars, _containers, max_leaves=12)


def _mutations():
    keys = [
        ["duration"],
        ["seed"],
        ["markers", "size"],
        ["markers", "items"],
        ["markers", "items", 0],
        ["markers", "items", 0, "position"],
        ["reference", "waypoints"],
        ["reference", "waypoints", 1],
        ["controller"],
        ["controller", "weights"],
        ["controller", "min_visible"],
        ["faults"],
        ["initial"],
        ["estimator_settings"],
        ["camera_mode"],
    ]
    return st.tuples(st.sampled_from(keys), yaml_values)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutations())
def test_scenario_loader_raises_only_config_errors(mutation):
    path, value = mutation
    d = copy.deepcopy(BASE)
    try:
        node, k = at(d, path)
        node[k] = value
    except (KeyError, IndexError, TypeError):
        return
    try:
        load_scenario(d)
    except ConfigError:
        pass


PLATFORM = yaml.safe_load((MODELS / "quadrotor.yaml").read_text())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(
        [
            ["mass"],
            ["inertia"],
            ["propellers"],
            ["propellers", 0],
            ["propellers", 0, "direction"],
            ["thrust"],
            ["thrust", "max"],
            ["camera"],
            ["camera", "resolution"],
            ["imu"],
            ["name"],
        ]
    ),
    yaml_values,
)
def test_platform_loader_raises_only_config_errors(path, value):
    d = copy.deepcopy(PLATFORM)
    node, k = at(d, path)
    node[k] = value
    try:
        load_platform(d)
    except ConfigError:
        pass
