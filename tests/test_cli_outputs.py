"""The command line as a new user meets it: --version, the bundled examples, run folders (refused when
not empty, --overwrite, the record of what ran, default names), one line and exit 2 for every
mistake, Ctrl-C on a sweep, the bench table."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import pcnmpc
from pcnmpc import run_scenario
from pcnmpc.apps.cli import main
from pcnmpc.apps.tables import format_bench
from pcnmpc.config import load_scenario
from pcnmpc.loop.folders import OutputError, prepare_run_dir
from pcnmpc.loop.record import _same, scenario_to_mapping, source_revision
from pcnmpc.resources import list_examples

from conftest import EXAMPLES, ROOT, short_file


def short(name="fig2_upper", duration=0.4, **changes):
    return load_scenario(EXAMPLES / f"{name}.yaml").with_changes(duration=duration, **changes)


def one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"pcnmpc {pcnmpc.__version__}"


def test_examples_lists_every_bundled_file(capsys):
    assert main(["examples"]) == 0
    out = capsys.readouterr().out
    found = list_examples()
    assert {"fig2_upper", "demo"} <= {n for n, _, _ in found["scenarios"]}
    assert {n for n, _, _ in found["platforms"]} == {
        p.stem for p in (ROOT / "models").glob("*.yaml")
    }
    assert {n for n, _, _ in found["scripts"]} == {p.name for p in EXAMPLES.glob("*.py")}
    assert [n for n, _, _ in found["sweeps"]] == ["sweep_fig2_mc"]
    for items in found.values():
        for name, _, _ in items:
            assert f"  {name} " in out, name


def test_examples_copy_then_run_from_the_copy(tmp_path, capsys):
    dest = tmp_path / "mine"
    assert main(["examples", "--copy", str(dest)]) == 0
    for p in [*EXAMPLES.glob("*.py"), *EXAMPLES.glob("*.yaml")]:
        assert (dest / "examples" / p.name).read_bytes() == p.read_bytes()
    assert (dest / "models" / "quadrotor.yaml").is_file()
    capsys.readouterr()
    # The copied scenario's relative platform path holds in the copy.
    assert main(["validate", str(dest / "examples" / "fig3_hexarotor.yaml")]) == 0
    assert "hexarotor" in capsys.readouterr().out
    # A second copy never overwrites the user's (maybe edited) files.
    (dest / "examples" / "fig2_upper.yaml").write_text("# mine\n")
    assert main(["examples", "--copy", str(dest)]) == 2
    assert "exist already" in one_error_line(capsys)
    assert (dest / "examples" / "fig2_upper.yaml").read_text() == "# mine\n"


def test_bundled_names_on_the_command_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no examples/ here: the names resolve to the bundled files
    assert main(["validate", "quadrotor"]) == 0
    assert "platform quadrotor" in capsys.readouterr().out
    assert main(["validate", "sweep_fig2_mc"]) == 0
    assert main(["mjcf", "hexarotor_tilted", "-o", "h.xml"]) == 0
    assert (tmp_path / "h.xml").read_text().startswith("<mujoco")


def test_non_empty_out_is_refused_and_overwrite_clears_it(tmp_path, capsys):
    scen = short_file(tmp_path)
    out = tmp_path / "o"
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--plot"]) == 0
    capsys.readouterr()
    (out / "old_figure.png").write_bytes(b"stale")
    before = (out / "summary.json").read_text()
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == 2
    assert "--overwrite" in one_error_line(capsys)
    assert (out / "summary.json").read_text() == before  # untouched
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert not (out / "old_figure.png").exists() and not (out / "trajectory.png").exists()
    assert json.loads((out / "summary.json").read_text())["completed"] is True


def test_overwrite_never_clears_a_folder_that_is_not_a_run_folder(tmp_path, capsys):
    scen = short_file(tmp_path)
    home = tmp_path / "home"
    (home / "thesis").mkdir(parents=True)
    (home / "thesis" / "chapter1.tex").write_text("precious")
    (home / "summary.json").write_text("{}")
    assert main(["run", str(scen), "--out", str(home), "--overwrite", "--quiet"]) == 2
    msg = one_error_line(capsys)
    assert "not a run folder" in msg and "thesis/" in msg
    assert (home / "thesis" / "chapter1.tex").read_text() == "precious"
    assert (home / "summary.json").read_text() == "{}"


@pytest.mark.parametrize("case", ["file", "under_a_file", "proc"])
def test_bad_out_is_one_line(case, tmp_path, capsys):
    scen = short_file(tmp_path)
    (tmp_path / "f").write_text("x")
    out = {"file": tmp_path / "f", "under_a_file": tmp_path / "f" / "sub", "proc": "/proc/pcnmpc"}
    assert main(["run", str(scen), "--out", str(out[case]), "--quiet"]) == 2
    assert "--out" in one_error_line(capsys)
    assert main(["sweep", "sweep_fig2_mc", "--out", str(out[case]), "--quiet"]) == 2
    assert "--out" in one_error_line(capsys)
    with pytest.raises(OutputError):
        run_scenario(short(), out=out[case])


def test_workers_below_one_is_one_line(capsys):
    assert main(["sweep", "sweep_fig2_mc", "--workers", "0"]) == 2
    assert "--workers" in one_error_line(capsys)


def test_run_folder_records_what_ran_and_flies_it_again(tmp_path):
    sc = short("fig3_hexarotor", duration=0.5)
    a = run_scenario(sc, out=tmp_path / "a", perception=False, camera="geometric")
    rec = tmp_path / "a" / "scenario.yaml"
    again = load_scenario(rec)
    # The scenario as run: overrides applied, every field the same.
    assert again.controller.perception is False and again.platform.name == "hexarotor_tilted"
    assert _same(again, sc.with_controller(perception=False))
    assert not _same(again, sc)  # the comparison can tell them apart
    b = run_scenario(str(rec), out=tmp_path / "b")
    for k, v in a.log.items():
        if v.dtype != object and not k.endswith("_us"):  # solver timings differ, nothing else
            assert np.array_equal(v, b.log[k], equal_nan=v.dtype.kind == "f"), k
    assert (tmp_path / "a" / "version").read_text() == pcnmpc.__version__ + "\n"
    from_source = Path(pcnmpc.__file__).resolve().is_relative_to((ROOT / "python").resolve())
    rev = subprocess.run(
        ["git", "-C", str(ROOT), "describe", "--always", "--dirty", "--tags"],
        capture_output=True,
        text=True,
    )
    if from_source and rev.returncode == 0:  # run from a source tree: its revision is recorded
        assert (tmp_path / "a" / "revision").read_text().strip() == source_revision()
        assert source_revision().split("-dirty")[0] == rev.stdout.strip().split("-dirty")[0]
    else:  # an installed package has no revision to record
        assert not (tmp_path / "a" / "revision").exists()


def test_every_bundled_scenario_is_recorded_exactly():
    for path in sorted(EXAMPLES.glob("*.yaml")):
        if "sweep" in path.name:
            continue
        sc = load_scenario(path)
        assert _same(load_scenario(yaml.safe_load(yaml.safe_dump(scenario_to_mapping(sc)))), sc)


def test_default_folders_never_collide(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = short_file(tmp_path, "a/s.yaml", name="same")
    second = short_file(tmp_path, "b/s.yaml", name="same", seed=3)
    assert main(["run", str(first), "--quiet"]) == 0
    assert main(["run", str(second), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "-> runs/same\n" in out and "-> runs/same_2\n" in out
    assert load_scenario(tmp_path / "runs" / "same" / "scenario.yaml").seed == 0
    assert load_scenario(tmp_path / "runs" / "same_2" / "scenario.yaml").seed == 3
    # --overwrite without --out replaces runs/<name> itself.
    assert main(["run", str(second), "--quiet", "--overwrite"]) == 0
    assert load_scenario(tmp_path / "runs" / "same" / "scenario.yaml").seed == 3
    assert not (tmp_path / "runs" / "same_3").exists()


def test_interrupted_run_still_draws_its_figures(tmp_path):
    def interrupt(loop, t):
        if t >= 0.3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenario(short(duration=2.0), out=tmp_path, plot=True, on_control=interrupt)
    assert json.loads((tmp_path / "summary.json").read_text())["interrupted"] is True
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
    assert (tmp_path / "scenario.yaml").is_file()


def test_prepare_run_dir_clears_only_run_outputs(tmp_path):
    d = tmp_path / "r"
    (d / "baseline").mkdir(parents=True)
    for name in ("log.npz", "summary.json", "x.png", ".log.npz.abc.tmp", "baseline/summary.json"):
        (d / name).write_text("")
    assert prepare_run_dir(d, overwrite=True) == d and list(d.iterdir()) == []
    (d / "baseline").mkdir()
    (d / "baseline" / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="baseline/notes.txt"):
        prepare_run_dir(d, overwrite=True)
    assert (d / "baseline" / "notes.txt").read_text() == "mine"


GL_SCRIPT = """
import mujoco  # before pcnmpc: MuJoCo picks its GL back end now
import pcnmpc
from pcnmpc.config import load_scenario
from pcnmpc.vision.gl import GLBackendError
sc = load_scenario({path!r}).with_changes(duration=0.1)
try:
    pcnmpc.run_scenario(sc, camera="rendered")
except GLBackendError as exc:
    print("GLBackendError:", exc)
"""


def _no_display_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("MUJOCO_GL", None)
    env.update(extra)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return env


def test_gl_back_end_that_cannot_render_mujoco_imported_first():
    r = subprocess.run(
        [sys.executable, "-c", GL_SCRIPT.format(path=str(EXAMPLES / "fig2_upper.yaml"))],
        capture_output=True,
        text=True,
        env=_no_display_env(),
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "GLBackendError:" in r.stdout and "MUJOCO_GL=egl" in r.stdout
    assert "imported before pcnmpc" in r.stdout


def test_gl_back_end_glfw_without_display_is_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "pcnmpc", "run", str(short_file(tmp_path)), "--camera", "rendered"]
        + ["--out", str(tmp_path / "o"), "--quiet"],
        capture_output=True,
        text=True,
        env=_no_display_env(MUJOCO_GL="glfw"),
        timeout=120,
    )
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "MUJOCO_GL=glfw" in err[0] and "MUJOCO_GL=egl" in err[0], err


@pytest.mark.slow
def test_ctrl_c_on_a_sweep_is_one_line(tmp_path):
    short_file(tmp_path, duration=60.0)  # still flying when the signal comes, however fast
    sweep = tmp_path / "sw.yaml"
    sweep.write_text(yaml.safe_dump({"name": "sw", "scenario": "s.yaml", "seeds": [0, 1, 2, 3]}))
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pcnmpc", "sweep", str(sweep), "--out", str(out), "--workers", "2"]
        + ["--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's Ctrl-C sees it
        # As from a terminal: SIGINT not ignored (a shell's background job ignores it, and pytest
        # may be one: an ignored SIGINT is inherited through exec).
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.glob("run*/scenario.yaml")):
        time.sleep(0.1)
    time.sleep(0.5)
    assert proc.poll() is None, proc.communicate()  # still flying its first runs
    os.killpg(proc.pid, signal.SIGINT)  # the whole group, workers included
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted"), err


def _children(pid):
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_sweep_workers_leave_ctrl_c_to_the_parent(tmp_path):
    """SIGINT that reaches a worker (a terminal sends it to the whole group) neither stops its run
    nor prints a traceback: the parent alone decides, and stops the workers itself."""
    short_file(tmp_path, duration=1.5)
    sweep = tmp_path / "sw.yaml"
    sweep.write_text(yaml.safe_dump({"name": "sw", "scenario": "s.yaml", "seeds": [0, 1]}))
    proc = subprocess.Popen(
        [sys.executable, "-m", "pcnmpc", "sweep", str(sweep), "--out", str(tmp_path / "out")]
        + ["--workers", "2", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    kids = []
    while time.time() < deadline and len(kids) < 2 and proc.poll() is None:
        kids = [k for k in _children(proc.pid) if k != proc.pid]
        time.sleep(0.02)
    assert kids, "no worker started"
    for _ in range(3):  # while they import and while they fly
        for k in kids:
            try:
                os.kill(k, signal.SIGINT)
            except ProcessLookupError:
                pass
        time.sleep(0.4)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "2 runs: 2 ok, 0 failed" in out


def test_bench_table_has_units(capsys):
    table = format_bench(
        {
            "rti_quadrotor_n25_m10": {"median": 485.0, "p99": 686.0, "min": 400.0, "samples": 9},
            "rti_scaling": {"nodes": [10, 25], "median_us": [232.0, 598.0]},
            "closed_loop_rtf_geometric": 5.1,
            "broken": {"error": "RuntimeError: x"},
            "machine": {"cpu": "cpu", "cores": 2},
        }
    )
    lines = table.splitlines()
    assert lines[0] == "machine: cpu cpu, cores 2"
    row = next(r for r in lines if r.startswith("rti_quadrotor_n25_m10"))
    assert "485 / 686 / 400" in row and "us (median / p99 / min)" in row and "9 samples" in row
    assert any("232 / 598" in r and "nodes 10 / 25" in r for r in lines)
    assert any("5.1" in r and "x real time" in r for r in lines)
    assert any(r.startswith("broken") and "failed" in r for r in lines)
    assert main(["bench", "--quick", "--only", "platform"]) == 0
    out = capsys.readouterr().out
    assert "us (median / p99 / min)" in out and "{" not in out


def test_citation_and_changelog_follow_the_version():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["version"] == pcnmpc.__version__
    paper = cff["preferred-citation"]
    assert paper["title"].startswith("Enforcing Vision-Based Localization")
    assert [a["family-names"] for a in paper["authors"]] == ["Jacquet", "Franchi"]
    log = (ROOT / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in log and f"## [{pcnmpc.__version__}] - " in log
