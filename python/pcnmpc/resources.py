"""Where the bundled platform files and scenarios are (installed package or source tree).

A bundled file can be named without its folder: ``quadrotor`` is ``models/quadrotor.yaml`` and
``fig2_upper`` is ``examples/fig2_upper.yaml`` (:func:`bundled`, used by the loaders in
:mod:`pcnmpc.config`).
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "KINDS",
    "bundled",
    "bundled_names",
    "examples_dir",
    "is_bare_name",
    "list_examples",
    "models_dir",
]

_PKG = Path(__file__).resolve().parent

KINDS = ("models", "examples")  # the bundled folders: platforms, and scenarios and sweeps


def _find(name: str) -> Path:
    installed = _PKG / "data" / name
    if installed.is_dir():
        return installed
    source = _PKG.parents[1] / name  # python/pcnmpc -> repository root
    if source.is_dir():
        return source
    raise FileNotFoundError(f"pcnmpc: bundled folder {name!r} not found")


def models_dir() -> Path:
    return _find("models")


def examples_dir() -> Path:
    return _find("examples")


def is_bare_name(ref: str | Path) -> bool:
    """A name such as ``quadrotor``: no folder, no suffix (so it may name a bundled file)."""
    s = str(ref)
    return (
        bool(s) and "/" not in s and "\\" not in s and Path(s).suffix == "" and s not in (".", "..")
    )


def bundled_names(kinds: tuple[str, ...] = KINDS) -> list[str]:
    """The names of the bundled YAML files in these folders (``models``, ``examples``), sorted."""
    names: set[str] = set()
    for kind in kinds:
        try:
            names.update(p.stem for p in _find(kind).glob("*.yaml"))
        except FileNotFoundError:
            continue
    return sorted(names)


def bundled(name: str, kinds: tuple[str, ...] = KINDS) -> Path | None:
    """The bundled ``<kind>/<name>.yaml`` of the first folder that has it, or None."""
    if not is_bare_name(name):
        return None
    for kind in kinds:
        try:
            path = _find(kind) / f"{name}.yaml"
        except FileNotFoundError:
            continue
        if path.is_file():
            return path
    return None


# ---------------------------------------------------------------------------------- the listing


def _first_comment(path: Path) -> str:
    """The first line of a file's leading comment or docstring: what the file is."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return ""
    for line in lines[:12]:
        s = line.strip()
        if s.startswith("#!") or not s:
            continue
        if s.startswith("#"):
            return s.lstrip("#").strip()
        if s.startswith(('"""', "'''")):
            return s.strip("\"' ").strip() or next(
                (x.strip() for x in lines[lines.index(line) + 1 :] if x.strip()), ""
            )
        break
    return ""


def list_examples() -> dict[str, list[tuple[str, Path, str]]]:
    """The bundled files as ``{kind: [(name, path, what), ...]}``, kinds ``scenarios``, ``sweeps``,
    ``platforms`` and ``scripts`` (a sweep is a YAML file with a ``scenario:`` and no ``platform:``)."""
    import yaml

    out: dict[str, list[tuple[str, Path, str]]] = {
        "scenarios": [],
        "sweeps": [],
        "platforms": [],
        "scripts": [],
    }
    ex = examples_dir()
    for path in sorted(ex.glob("*.yaml")):
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError):
            data = None
        sweep = isinstance(data, dict) and "scenario" in data and "platform" not in data
        out["sweeps" if sweep else "scenarios"].append((path.stem, path, _first_comment(path)))
    for path in sorted(ex.glob("*.py")):
        out["scripts"].append((path.name, path, _first_comment(path)))
    for path in sorted(models_dir().glob("*.yaml")):
        out["platforms"].append((path.stem, path, _first_comment(path)))
    return out
