"""Finding and reading the YAML files: paths, bundled names, the safe loader.

A reference to a file is a path, relative to the folder of the file that names it (or to the working
directory on the command line and in the API), or the bare name of a bundled file (``quadrotor``,
``fig2_upper``) when no ``NAME.yaml`` is there. Every failure is one ConfigError that says where
the path was looked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .. import resources
from ..errors import ConfigError

__all__ = ["load_yaml", "resolve_file"]

_WHAT = {"models": "platforms", "examples": "examples"}


def _bundled_list(kinds: tuple[str, ...]) -> str:
    names = resources.bundled_names(kinds)
    what = " and ".join(_WHAT.get(k, k) for k in kinds)
    return f"bundled {what}: {', '.join(names)}" if names else f"no bundled {what}"


def _directory(path: Path) -> str:
    inside = sorted(p.name for p in path.glob("*.yaml"))
    hint = f" (its YAML files: {', '.join(inside[:8])}{', ...' if len(inside) > 8 else ''})"
    return f"is a directory, not a YAML file{hint if inside else ''}"


def resolve_file(
    ref: str | Path,
    *,
    base: Path | None = None,
    kinds: tuple[str, ...] = resources.KINDS,
    source: str | None = None,
    field: str = "",
    what: str = "file",
) -> tuple[Path, str]:
    """Where ``ref`` is: ``(path, shown)``, ``shown`` the name to use in messages.

    ``base`` is the folder a relative path is resolved against (default: the working directory);
    a bare name with no ``NAME.yaml`` (or ``NAME``) file there is looked up among the bundled files
    of ``kinds``. ``source`` and ``field`` name where ``ref`` was written, for the error.
    """
    folder = (base or Path.cwd()).resolve()
    p = Path(ref).expanduser()
    full = p if p.is_absolute() else folder / p
    named = bool(source or field)  # named in a file ("file: field: problem"), or on its own

    def error(problem: str) -> ConfigError:
        if named:
            return ConfigError(source, field, f"{what} file {ref} {problem}")
        return ConfigError(str(ref), "", problem)

    def not_found(rest: str) -> ConfigError:
        if named:
            return ConfigError(source, field, f"{what} file not found: {ref}{rest}")
        return ConfigError(str(ref), "", f"file not found{rest}")

    if resources.is_bare_name(ref):
        for candidate in (folder / f"{p}.yaml", full):
            if candidate.is_file():
                return candidate, str(candidate)
        found = resources.bundled(str(ref), kinds)
        if found is not None:
            return found, str(found)
        if full.is_dir():
            raise error(_directory(full))
        raise not_found(
            f": neither {folder / p}.yaml nor a bundled file of that name ({_bundled_list(kinds)})"
        )
    if full.is_file():
        return full, str(full if named else ref)
    if full.is_dir():
        raise error(_directory(full))
    where = "" if p.is_absolute() else f" (resolved against {folder}: {full.resolve()})"
    hint = ""
    if p.suffix in (".yaml", ".yml") and resources.bundled(p.stem, kinds) is not None:
        hint = (
            f"; for the bundled one write {field}: {p.stem}"
            if field
            else f"; the bundled one is named {p.stem}"
        )
    raise not_found(f"{where}{hint}")


def load_yaml(path: str | Path, *, kinds: tuple[str, ...] = resources.KINDS) -> Any:
    """Read a YAML file (a path or a bundled name) with the safe loader.

    A missing, unreadable or unparsable file is a ConfigError naming it.
    """
    resolved, shown = resolve_file(path, kinds=kinds)
    return read_yaml(resolved, shown)


def read_yaml(path: Path, shown: str | None = None) -> Any:
    """Parse one YAML file with the safe loader (``shown`` names it in errors)."""
    shown = shown or str(path)
    try:
        with path.open("r", encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(shown, "", f"not valid YAML{where}") from None
    except UnicodeDecodeError:
        raise ConfigError(shown, "", "not a UTF-8 text file") from None
    except OSError as exc:
        raise ConfigError(shown, "", f"cannot be read ({exc.strerror or exc})") from None
