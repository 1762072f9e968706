"""The tunable settings of ``pcnmpc tune``: every weight of the objective, n_min / n_max, nu, mu, the
perception switch and the count model, applied to a flying controller or written back into a
scenario file that ``pcnmpc run`` flies identically."""

from __future__ import annotations

import copy
import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..config import ControllerConfig, ControllerWeights, ScenarioConfig, load_yaml
from ..errors import PcnmpcError
from ..io import atomic_write_text

__all__ = ["SCALAR_WEIGHTS", "VECTOR_WEIGHTS", "TuneSettings", "save_tuned_scenario"]

VECTOR_WEIGHTS = ("position", "velocity", "orientation", "angular_velocity")
SCALAR_WEIGHTS = ("thrust", "input", "vision")


@dataclass
class TuneSettings:
    """One snapshot of the tunables (the ``controller:`` fields a person tunes live)."""

    weights: dict[str, Any]  # vector weights: (3,) arrays; scalar weights: floats
    min_visible: int
    max_visible: int | None
    steepness: float
    quality_decay: float
    perception: bool
    count_model: str

    @classmethod
    def from_config(cls, cfg: ControllerConfig) -> TuneSettings:
        w = cfg.weights
        weights: dict[str, Any] = {k: np.array(getattr(w, k), dtype=float) for k in VECTOR_WEIGHTS}
        weights.update({k: float(getattr(w, k)) for k in SCALAR_WEIGHTS})
        return cls(
            weights=weights,
            min_visible=int(cfg.min_visible),
            max_visible=None if cfg.max_visible is None else int(cfg.max_visible),
            steepness=float(cfg.steepness),
            quality_decay=float(cfg.quality_decay),
            perception=bool(cfg.perception),
            count_model=str(cfg.count_model),
        )

    def copy(self) -> TuneSettings:
        return copy.deepcopy(self)

    def apply(self, controller: Any) -> None:
        """Set every tunable on a (flying) :class:`pcnmpc.control.Controller`: effective at its
        next step, without a rebuild."""
        for k in VECTOR_WEIGHTS + SCALAR_WEIGHTS:
            controller.set_weight(k, self.weights[k])
        controller.max_visible = None  # n_min first, then its upper bound (n_min <= n_max)
        controller.min_visible = self.min_visible
        controller.max_visible = self.max_visible
        controller.steepness = self.steepness
        controller.quality_decay = self.quality_decay
        controller.perception = self.perception
        controller.count_model = self.count_model

    def controller_config(self, base: ControllerConfig) -> ControllerConfig:
        """``base`` (horizon, nodes, rate) with these tunables."""
        weights = ControllerWeights(
            **{k: np.array(self.weights[k], dtype=float) for k in VECTOR_WEIGHTS},
            **{k: float(self.weights[k]) for k in SCALAR_WEIGHTS},
        )
        return dataclasses.replace(
            base,
            perception=self.perception,
            min_visible=self.min_visible,
            max_visible=self.max_visible,
            steepness=self.steepness,
            quality_decay=self.quality_decay,
            count_model=self.count_model,
            weights=weights,
        )

    def scenario(self, scenario: ScenarioConfig) -> ScenarioConfig:
        """``scenario`` with these tunables (what a reset flies)."""
        return scenario.with_changes(controller=self.controller_config(scenario.controller))

    def controller_mapping(self) -> dict[str, Any]:
        """The tunables as ``controller:`` fields of a scenario file (formats.md)."""
        return {
            "perception": self.perception,
            "min_visible": self.min_visible,
            "max_visible": self.max_visible,
            "steepness": self.steepness,
            "quality_decay": self.quality_decay,
            "count_model": self.count_model,
            "weights": {
                **{k: [float(v) for v in self.weights[k]] for k in VECTOR_WEIGHTS},
                **{k: float(self.weights[k]) for k in SCALAR_WEIGHTS},
            },
        }


def save_tuned_scenario(scenario: ScenarioConfig, settings: TuneSettings, path: str | Path) -> Path:
    """Write ``scenario`` with the tuned values as a scenario file (atomically).

    The file is the scenario's own file with its ``controller:`` tunables, ``camera_mode``,
    ``duration``, ``seed`` and ``estimator`` replaced by the values flown and its ``platform:``
    path made relative to the new file, so ``pcnmpc run`` flies it exactly as the tuning page
    does after a reset. Floats are written with ``repr``, which reads back to the same number.
    """
    src = scenario.source
    if not src or not Path(src).is_file():
        raise PcnmpcError(
            f"save: the scenario was not loaded from a file ({src!r}); load it with load_scenario"
        )
    out = Path(path)
    data = load_yaml(src)
    if not isinstance(data, dict):  # load_scenario accepted it, so this cannot happen
        raise PcnmpcError(f"{src}: not a mapping")
    data = dict(data)
    plat = data.get("platform")
    if isinstance(plat, str):
        ppath = Path(plat)
        if not ppath.is_absolute():
            ppath = Path(src).resolve().parent / ppath
        if ppath.is_file():
            data["platform"] = os.path.relpath(ppath.resolve(), out.resolve().parent)
    data["duration"] = float(scenario.duration)
    data["seed"] = int(scenario.seed)
    data["camera_mode"] = scenario.camera_mode
    data["estimator"] = scenario.estimator
    controller = dict(data.get("controller") or {})
    controller.update(settings.controller_mapping())
    data["controller"] = controller
    header = f"# Tuned with `pcnmpc tune` from {Path(src).name}: `pcnmpc run` flies this file.\n"
    text = header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, text)
    return out
