"""Malformed platform files: one clear message naming the file and the field, API and CLI."""

import copy
import subprocess
import sys

import pytest
import yaml

from pcnmpc.apps.cli import main
from pcnmpc.config import load_platform
from pcnmpc.errors import ConfigError

from conftest import MODELS

BASE = yaml.safe_load((MODELS / "quadrotor.yaml").read_text())


def mutate(fn):
    d = copy.deepcopy(BASE)
    fn(d)
    return d


def _set(path, value):
    def fn(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value

    return fn


def _del(path):
    def fn(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]

    return fn


CASES = {
    "np_below_4": (
        lambda d: d.__setitem__("propellers", d["propellers"][:3]),
        "propellers",
        "at least 4",
    ),
    "zero_direction": (
        _set(["propellers", 2, "direction"], [0, 0, 0]),
        "propellers[2].direction",
        "zero vector",
    ),
    "non_unit_direction": (
        _set(["propellers", 1, "direction"], [0, 0, 2]),
        "propellers[1].direction",
        "unit",
    ),
    "inertia_not_pd": (_set(["inertia"], [0.015, -0.015, 0.027]), "inertia", "positive definite"),
    "inertia_not_symmetric": (
        _set(["inertia"], [[0.015, 0.001, 0], [0, 0.015, 0], [0, 0, 0.027]]),
        "inertia",
        "symmetric",
    ),
    "min_ge_max": (_set(["thrust", "min"], 7.0), "thrust.max", "thrust.min"),
    "hover_infeasible": (_set(["thrust", "max"], 2.0), "thrust.max", "hover infeasible"),
    "rank_deficient": (
        lambda d: d.__setitem__(
            "propellers", [{"position": [0, 0, 0], "direction": [0, 0, 1], "spin": 1}] * 4
        ),
        "propellers",
        "rank",
    ),
    "unknown_field": (_set(["colour"], "red"), "colour", "unknown field"),
    "unknown_nested_field": (_set(["camera", "zoom"], 2), "camera.zoom", "unknown field"),
    "wrong_type": (_set(["mass"], "heavy"), "mass", "expected a number"),
    "missing_field": (_del(["drag_coefficient"]), "drag_coefficient", "missing"),
    "negative_mass": (_set(["mass"], -1.0), "mass", "> 0"),
    "fov_too_large": (_set(["camera", "fov_h"], 3.2), "camera.fov_h", "(0, pi)"),
    "fov_zero": (_set(["camera", "fov_h"], 0.0), "camera.fov_h", "(0, pi)"),
    "bad_resolution": (_set(["camera", "resolution"], [640]), "camera.resolution", "width, height"),
    "fractional_resolution": (
        _set(["camera", "resolution"], [640.5, 480]),
        "camera.resolution[0]",
        "integer",
    ),
    "bad_spin": (_set(["propellers", 0, "spin"], 0), "propellers[0].spin", "1 or -1"),
    "rate_min_positive": (_set(["thrust", "rate_min"], 5.0), "thrust.rate_min", "< 0"),
    "bool_as_number": (_set(["mass"], True), "mass", "expected a number"),
    "look_unknown": (_set(["camera", "look"], "up"), "camera.look", "must be one of"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_platform_api(case, tmp_path):
    fn, field, words = CASES[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(yaml.safe_dump(mutate(fn)))
    with pytest.raises(ConfigError) as exc:
        load_platform(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: {field}: "), msg
    assert words in msg, msg
    assert exc.value.field == field


@pytest.mark.parametrize("case", sorted(CASES))
def test_malformed_platform_cli(case, tmp_path, capsys):
    fn, field, words = CASES[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(yaml.safe_dump(mutate(fn)))
    assert main(["validate", str(path)]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and words in lines[0]
    assert "Traceback" not in out.err


def test_not_yaml_and_not_a_mapping(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    assert main(["validate", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_platform(lst)


def test_unsafe_yaml_tags_are_refused(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text("name: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_platform(evil)


def test_validate_good_files_prints_ok(capsys):
    for f in sorted(MODELS.glob("*.yaml")):
        assert main(["validate", str(f)]) == 0
        out = capsys.readouterr().out.splitlines()
        assert out[0] == "ok" and "np=" in out[1] and "rank" in out[1]


def test_validate_subprocess_exit_code(tmp_path):
    path = tmp_path / "neg.yaml"
    path.write_text(yaml.safe_dump(mutate(_set(["mass"], -2))))
    r = subprocess.run(
        [sys.executable, "-m", "pcnmpc", "validate", str(path)], capture_output=True, text=True
    )
    assert r.returncode == 2 and "mass" in r.stderr and "Traceback" not in r.stderr


def test_direction_as_tilt():
    d = mutate(lambda d: None)
    for p in d["propellers"]:
        del p["direction"]
        p["tilt_deg"] = 0.0
    cfg = load_platform(d)
    assert cfg.allocation_rank() == 4
