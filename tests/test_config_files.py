"""Files by path or by bundled name (issue 13): ``platform: quadrotor`` in a scenario anywhere,
``pcnmpc validate quadrotor``, ``pcnmpc run fig2_upper``; relative paths against the file that names
them, and errors that say where they looked."""

import copy

import pytest
import yaml

import pcnmpc.apps.run as app_run
from pcnmpc import resources
from pcnmpc.apps.cli import main
from pcnmpc.config import load_platform, load_scenario
from pcnmpc.errors import ConfigError
from pcnmpc.experiments.sweep import load_sweep

from conftest import EXAMPLES, MODELS

SCENARIO = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())


def write_scenario(folder, platform):
    d = copy.deepcopy(SCENARIO)
    d["platform"] = platform
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_bundled_names_are_the_shipped_files():
    assert resources.bundled("quadrotor") == resources.models_dir() / "quadrotor.yaml"
    assert resources.bundled("fig2_upper") == resources.examples_dir() / "fig2_upper.yaml"
    assert resources.bundled("fig2_upper", ("models",)) is None
    assert resources.bundled("../models/quadrotor") is None  # a path is never a name
    assert set(resources.bundled_names(("models",))) == {p.stem for p in MODELS.glob("*.yaml")}


def test_platform_by_name_in_a_scenario_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(write_scenario(tmp_path / "far" / "away", "quadrotor"))
    assert sc.platform.name == "quadrotor"
    assert sc.platform.source == str(resources.models_dir() / "quadrotor.yaml")
    # Inline in a mapping too (resolved against the working directory, then the bundled files).
    d = copy.deepcopy(SCENARIO)
    d["platform"] = "hexarotor_tilted"
    assert load_scenario(d).platform.num_propellers == 6


def test_a_local_file_of_that_name_wins_over_the_bundled_one(tmp_path):
    local = yaml.safe_load((MODELS / "quadrotor.yaml").read_text())
    local["mass"] = 0.8
    (tmp_path / "quadrotor.yaml").write_text(yaml.safe_dump(local))
    sc = load_scenario(write_scenario(tmp_path, "quadrotor"))
    assert sc.platform.mass == 0.8
    assert sc.platform.source == str(tmp_path / "quadrotor.yaml")


def test_relative_path_not_found_says_where_it_was_resolved(tmp_path):
    p = write_scenario(tmp_path / "copied", "../models/quadrotor.yaml")
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    folder = (tmp_path / "copied").resolve()
    assert msg == (
        f"{p}: platform: platform file not found: ../models/quadrotor.yaml "
        f"(resolved against {folder}: {(tmp_path / 'models' / 'quadrotor.yaml').resolve()}); "
        "for the bundled one write platform: quadrotor"
    )


def test_unknown_name_lists_the_bundled_ones(tmp_path):
    p = write_scenario(tmp_path, "quadrocopter")
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    assert exc.value.field == "platform"
    for name in ("quadrotor", "hexarotor_tilted"):
        assert name in exc.value.problem
    assert "fig2_upper" not in exc.value.problem  # a scenario is no platform


def test_validate_by_name_from_an_empty_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for name, first in (
        ("quadrotor", "platform quadrotor"),
        ("fig2_upper", "scenario fig2_upper"),
        ("sweep_fig2_mc", "sweep fig2_upper_mc"),
    ):
        assert main(["validate", name]) == 0, name
        out = capsys.readouterr().out.splitlines()
        assert out[0] == "ok" and out[1].startswith(first)


def test_validate_unknown_name_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["validate", "quadrocopter"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "quadrocopter" in err[0] and "quadrotor" in err[0]


def test_validate_a_directory_says_so(tmp_path, monkeypatch, capsys):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "a.yaml").write_text("name: x\n")
    for arg in (str(tmp_path / "cfg"), str(MODELS)):
        assert main(["validate", arg]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "is a directory" in err[0] and "Traceback" not in err[0], err
    monkeypatch.chdir(tmp_path)
    assert main(["validate", "cfg"]) == 2  # a bare name that is only a folder here
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a directory" in err[0] and "a.yaml" in err[0]


def test_run_by_name_loads_the_bundled_scenario(tmp_path, monkeypatch):
    """``pcnmpc run fig2_upper`` from an empty folder: the loop gets the bundled scenario."""
    monkeypatch.chdir(tmp_path)
    seen = []

    def stop(sc, **kw):
        seen.append(sc)
        raise KeyboardInterrupt

    monkeypatch.setattr(app_run, "run_scenario", stop)
    main(["run", "fig2_upper", "--out", str(tmp_path / "o"), "--quiet"])
    assert [sc.name for sc in seen] == ["fig2_upper"]
    assert seen[0].source == str(resources.examples_dir() / "fig2_upper.yaml")


def test_sweep_names_a_bundled_scenario(tmp_path):
    p = tmp_path / "sw.yaml"
    p.write_text(yaml.safe_dump({"name": "sw", "scenario": "fig2_upper", "seeds": [0, 1]}))
    cfg = load_sweep(p)
    assert cfg.scenario_path == resources.examples_dir() / "fig2_upper.yaml"
    # The platform the bundled scenario names by a relative path reaches the workers absolute.
    assert cfg.tasks(tmp_path)[0].scenario["platform"] == str(
        (resources.models_dir() / "quadrotor.yaml").resolve()
    )


def test_mjcf_and_load_platform_by_name():
    assert load_platform("hexarotor_tilted").num_propellers == 6
    with pytest.raises(ConfigError, match="bundled platforms: hexarotor_tilted, quadrotor"):
        load_platform("fig2_upper")
