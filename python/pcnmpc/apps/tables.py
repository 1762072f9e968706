"""Plain-text tables for people: ``pcnmpc bench`` without ``--json``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["format_bench"]

_TIMING = ("median", "p99", "min")


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _unit_of(key: str) -> str:
    if key.endswith("_us"):
        return "us"
    if key.endswith("_ms"):
        return "ms"
    if key.endswith("_m"):
        return "m"
    if key.endswith("_deg"):
        return "deg"
    if "rtf" in key:
        return "x real time"
    if key.endswith("difference"):
        return "N/s"
    if key.endswith("_rate") or key.endswith("rate_predicted"):
        return "share"
    return ""


def _extras(entry: Mapping[str, Any]) -> str:
    parts = []
    for k, v in entry.items():
        if k in _TIMING or k == "samples" or isinstance(v, (dict, list)):
            continue
        unit = _unit_of(k)
        parts.append(f"{k} {_num(v)}{' ' + unit if unit and unit != 'share' else ''}")
    return ", ".join(parts)


def format_bench(result: Mapping[str, Any]) -> str:
    """One row per benchmark: median / p99 / min in microseconds (us) over the repetitions after a
    warm-up, or the value with its unit; scaling series as lists; errors as they came."""
    rows: list[tuple[str, str, str, str]] = []  # name, value, unit, note

    def add(name: str, entry: Any) -> None:
        if isinstance(entry, Mapping) and "error" in entry:
            rows.append((name, "failed", "", str(entry["error"])))
        elif isinstance(entry, Mapping) and all(k in entry for k in _TIMING):
            value = " / ".join(_num(entry[k]) for k in _TIMING)
            note = _extras(entry)
            if "samples" in entry:
                note = f"{entry['samples']} samples" + (f", {note}" if note else "")
            rows.append((name, value, "us (median / p99 / min)", note))
        elif isinstance(entry, Mapping) and any(isinstance(v, list) for v in entry.values()):
            axis = next(k for k, v in entry.items() if isinstance(v, list))
            for k, v in entry.items():
                if k == axis or not isinstance(v, list):
                    continue
                rows.append(
                    (
                        f"{name}.{k}",
                        " / ".join(_num(x) for x in v),
                        _unit_of(k),
                        f"{axis} " + " / ".join(_num(x) for x in entry[axis]),
                    )
                )
        elif isinstance(entry, Mapping):
            for k, v in entry.items():
                if isinstance(v, Mapping):
                    add(f"{name}.{k}", v)
                else:
                    rows.append((f"{name}.{k}", _num(v), _unit_of(k), ""))
        else:
            rows.append((name, _num(entry), _unit_of(name), ""))

    machine = result.get("machine")
    for name, entry in result.items():
        if name != "machine":
            add(name, entry)
    w0 = max((len(r[0]) for r in rows), default=9)
    w1 = max((len(r[1]) for r in rows), default=5)
    w2 = max((len(r[2]) for r in rows), default=4)
    lines = []
    if isinstance(machine, Mapping):
        lines.append("machine: " + ", ".join(f"{k} {v}" for k, v in machine.items()))
    lines.append(f"{'benchmark':{w0}s}  {'value':>{w1}s}  {'unit':{w2}s}  note")
    lines.append(f"{'-' * w0}  {'-' * w1}  {'-' * w2}  ----")
    for name, value, unit, note in rows:
        lines.append(f"{name:{w0}s}  {value:>{w1}s}  {unit:{w2}s}  {note}".rstrip())
    return "\n".join(lines)
