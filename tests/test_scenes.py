"""Random scenes (pcnmpc.scenes): seeded, accepted by the loader, feasible and hard for the baseline.

The feasibility claims of the generator are re-checked here with the simulator's own geometric camera
(its projection and detector gates, an implementation independent of the generator's) and with the
real reference trajectory.
"""

import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from pcnmpc.apps.cli import main
from pcnmpc.config import load_scenario
from pcnmpc.control.reference import WaypointTrajectory
from pcnmpc.loop.metrics import true_visible_log
from pcnmpc.scenes import SceneSettings, generate_scene, scene_scenario, write_scene
from pcnmpc.sim.markers import MarkerSpec
from pcnmpc.vision.geometric import GeometricCamera

from conftest import MODELS

PLATFORMS = ["quadrotor", "hexarotor_tilted", "quadrotor_forward"]
SEEDS = range(5)


def _yaw_quat(yaw):
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _camera(sc):
    specs = [MarkerSpec(m.id, tuple(m.position), tuple(m.rpy_deg)) for m in sc.markers.items]
    return GeometricCamera(sc.platform.camera, specs, sc.markers.size, np.random.default_rng(0))


@pytest.mark.parametrize("platform", PLATFORMS)
def test_scenes_are_seeded_and_accepted_by_the_loader(platform):
    a = scene_scenario(3, platform)
    assert a == scene_scenario(3, platform)  # a pure function of seed and platform
    assert a != scene_scenario(4, platform)
    sc = load_scenario(a)
    assert sc.controller.min_visible == 2 and len(sc.markers.items) >= 2
    assert sc.estimator_settings.max_markers >= len(sc.markers.items)
    assert 0.1 <= sc.markers.size <= 0.3
    assert 5.0 <= sc.duration <= 8.0
    assert sc.camera_mode == "geometric"


@pytest.mark.parametrize("platform", PLATFORMS)
def test_witness_keeps_n_min_in_view_and_the_reference_loses_them(platform):
    """With the simulator's camera: the witness path (level) sees >= n_min at every sample; the
    reference flown level has fewer than n_min marker centres in view for at least 1 s."""
    for seed in SEEDS:
        g = generate_scene(seed, platform)
        sc = load_scenario(g.scenario)
        cam = _camera(sc)
        n_min = sc.controller.min_visible
        seen_w = [
            len(cam.project(p, _yaw_quat(y)))
            for p, y in zip(g.witness_position, g.witness_yaw, strict=True)
        ]
        assert min(seen_w) >= n_min, (platform, seed)
        # The reference (the real one) flown level, judged by the runs' ground-truth count.
        ref = WaypointTrajectory.from_waypoints(sc.waypoints)
        p_ref, _, yaw_ref = ref(g.t)
        c = sc.platform.camera
        q_ref = np.array([_yaw_quat(y) for y in yaw_ref])
        mask = true_visible_log(
            p_ref, q_ref, c.position, c.R_BC, c.tan_half_h, c.tan_half_v, sc.markers.positions()
        )
        dt = g.t[1] - g.t[0]
        assert np.sum(mask.sum(axis=1) < n_min) * dt >= 1.0 - 1e-9, (platform, seed)
        # The witness is flyable: it starts at the initial pose, stays above the ground, and its
        # speed (two-waypoint quintic) stays moderate.
        assert np.allclose(g.witness_position[0], sc.initial_position, atol=1e-3)
        assert g.witness_position[:, 2].min() > 0.5
        v = np.linalg.norm(np.diff(g.witness_position, axis=0), axis=1) / dt
        assert v.max() < 2.0


@pytest.mark.parametrize("platform", PLATFORMS)
def test_placements_vary_over_seeds(platform):
    """Tag sizes, tilts off the surface, rotations about the normal, counts, clusters and gaps."""
    sizes, tilts, spins, counts, gaps = [], [], [], [], []
    kind = None
    for seed in range(12):
        g = generate_scene(seed, platform)
        sc = load_scenario(g.scenario)
        kind = g.kind
        sizes.append(sc.markers.size)
        counts.append(len(sc.markers.items))
        surface = np.array([0.0, 0.0, 1.0])
        if kind == "wall":  # the wall faces the start: its normal is minus the first view axis
            R0 = _rot_z(math.radians(sc.initial_yaw_deg)) @ sc.platform.camera.R_BC
            surface = -R0[:, 2]
            surface[2] = 0.0
            surface /= np.linalg.norm(surface)
        for m in sc.markers.items:
            n = m.normal
            tilts.append(math.degrees(math.acos(np.clip(n @ surface, -1.0, 1.0))))
            x = m.rotation[:, 0]
            e_h = np.cross([0.0, 0.0, 1.0], surface)  # an in-surface axis (x on the floor)
            e_h = e_h / np.linalg.norm(e_h) if kind == "wall" else np.array([1.0, 0.0, 0.0])
            e_v = np.cross(surface, e_h)
            spins.append(math.atan2(x @ e_v, x @ e_h))
        # Gaps: the witness count goes down to n_min somewhere (a stretch with just enough tags).
        gaps.append(int(g.witness_count.min() == sc.controller.min_visible))
    assert kind == ("wall" if platform == "quadrotor_forward" else "floor")
    assert min(sizes) >= 0.1 and max(sizes) <= 0.3 and max(sizes) - min(sizes) > 0.08
    tilts = np.array(tilts)
    assert tilts.max() <= 60.0 + 1e-6
    assert np.mean(tilts < 1.0) > 0.15 and np.mean(tilts > 30.0) > 0.15
    hist, _ = np.histogram(spins, bins=4, range=(-math.pi, math.pi))
    assert hist.min() > 0.1 * len(spins)  # rotations about the normal cover the circle
    assert max(counts) > min(counts) and min(counts) >= 2
    assert sum(gaps) >= 6


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_markers_lie_on_their_surface():
    for seed in range(6):
        sc = load_scenario(scene_scenario(seed, "quadrotor"))
        z = sc.markers.positions()[:, 2]
        assert (z >= 0.0).all() and (z < 0.5 * 1.25 * sc.markers.size + 0.01).all()
        sc = load_scenario(scene_scenario(seed, "quadrotor_forward"))
        R0 = _rot_z(math.radians(sc.initial_yaw_deg)) @ sc.platform.camera.R_BC
        ahead = sc.markers.positions() - sc.initial_position
        d = ahead @ R0[:, 2]  # distance along the first view axis: all on one wall
        assert d.max() - d.min() < 1.25 * sc.markers.size + 0.01 and d.min() > 1.5


def test_settings_and_bad_input():
    g = generate_scene(1, "quadrotor", n_min=3)
    assert g.scenario["controller"]["min_visible"] == 3 and g.witness_count.min() >= 3
    with pytest.raises(ValueError):
        SceneSettings(size_range=(0.3, 0.1))
    from pcnmpc.errors import ConfigError

    with pytest.raises(ConfigError, match="seed"):
        generate_scene(-1, "quadrotor")
    with pytest.raises(ConfigError, match="nope.yaml"):
        generate_scene(0, "nope.yaml")
    # Too few tags allowed to cover the path: no feasible scene, one error naming the seed.
    with pytest.raises(ConfigError, match="no feasible scene for seed 0"):
        generate_scene(0, MODELS / "quadrotor.yaml", max_markers=2, attempts=3)


def test_write_scene_relative_platform_and_cli(tmp_path, capsys):
    g = generate_scene(5, MODELS / "hexarotor_tilted.yaml")
    out = write_scene(tmp_path / "sub" / "s.yaml", g)
    data = yaml.safe_load(out.read_text())
    assert not data["platform"].startswith("/")
    assert load_scenario(out).markers.size == g.scenario["markers"]["size"]
    plat = str(MODELS / "hexarotor_tilted.yaml")
    assert main(["scene", "5", "--platform", plat, "-o", str(tmp_path / "c.yaml")]) == 0
    assert yaml.safe_load((tmp_path / "c.yaml").read_text())["markers"] == data["markers"]
    assert (
        main(["scene", "0", "--platform", "quadrotor_forward", "-o", str(tmp_path / "f.yaml")]) == 0
    )
    capsys.readouterr()
    assert main(["validate", str(tmp_path / "f.yaml")]) == 0
    assert capsys.readouterr().out.startswith("ok")
    for bad in (["-3", "--platform", "quadrotor"], ["1", "--platform", str(tmp_path / "no.yaml")]):
        assert main(["scene", *bad, "-o", str(tmp_path / "b.yaml")]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert not (tmp_path / "b.yaml").exists()
    # The module entry point too (the installed command), once.
    r = subprocess.run(
        [sys.executable, "-m", "pcnmpc", "scene", "2", "--platform", "quadrotor"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and yaml.safe_load(r.stdout)["name"] == "scene_quadrotor_2"
