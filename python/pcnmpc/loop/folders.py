"""Run folders: made writable up front, refused when they hold something, cleared only when asked and
only when everything in them is something a run writes (it is a user's disk)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from fnmatch import fnmatch
from pathlib import Path

from ..errors import PcnmpcError

__all__ = [
    "OutputError",
    "RUN_FILES",
    "free_run_dir",
    "make_folder",
    "prepare_run_dir",
    "unknown_entries",
]

# What a run writes into its folder (formats.md), and the leftovers of an atomic write. A folder that
# holds anything else is not cleared by ``overwrite``.
RUN_FILES = (
    "log.npz",
    "summary.json",
    "scenario.yaml",
    "version",
    "revision",
    "run.mcap",
    "*.png",
    ".*.tmp",
)
# Subfolders that are themselves run folders (``pcnmpc demo`` writes its baseline there).
RUN_SUBFOLDERS = ("baseline",)


class OutputError(PcnmpcError):
    """An output folder that cannot be used as asked (exists as a file, not writable, not empty)."""


def unknown_entries(folder: Path) -> list[str]:
    """Entries of ``folder`` that no run writes (relative names; empty for a run folder)."""
    unknown: list[str] = []
    for entry in sorted(folder.iterdir()):
        if entry.is_dir() and not entry.is_symlink():
            if entry.name in RUN_SUBFOLDERS:
                unknown += [f"{entry.name}/{n}" for n in unknown_entries(entry)]
            else:
                unknown.append(entry.name + "/")
        elif not any(fnmatch(entry.name, pat) for pat in RUN_FILES):
            unknown.append(entry.name)
    return unknown


def _short(names: Iterable[str], n: int = 3) -> str:
    names = list(names)
    more = f", ... ({len(names)} entries)" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def make_folder(folder: str | Path, option: str = "--out") -> Path:
    """``folder``, created with its parents if missing; a path that is a file or cannot be created
    is one :class:`OutputError` naming ``option``."""
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: exists and is not a folder; give a folder path")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"{option} {path}: cannot create the folder ({exc.strerror}); choose a writable path"
        ) from None
    return path


def prepare_run_dir(folder: str | Path, *, overwrite: bool = False, option: str = "--out") -> Path:
    """Make ``folder`` ready for a new run and return it.

    A missing folder is created; an empty one is used. A non-empty one is refused unless
    ``overwrite``, which clears it first, and only if everything in it is what a run writes
    (:data:`RUN_FILES`); anything else is never deleted. Every refusal is one :class:`OutputError`
    that says what to do.
    """
    path = make_folder(folder, option)
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: the folder is not writable; choose a writable path")
    entries = sorted(p.name for p in path.iterdir())
    if not entries:
        return path
    if not overwrite:
        raise OutputError(
            f"{option} {path}: the folder is not empty ({_short(entries)}); pass --overwrite to "
            f"replace the run in it, or choose another folder"
        )
    unknown = unknown_entries(path)
    if unknown:
        raise OutputError(
            f"{option} {path}: not a run folder (it holds {_short(unknown)}), so --overwrite does "
            f"not clear it; choose another folder or empty it yourself"
        )
    for entry in path.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    return path


def free_run_dir(base: str | Path) -> Path:
    """``base`` if it is missing or empty, else the first missing or empty ``base_2``, ``base_3``...

    Default folder names never collide silently: two scenarios with the same name (or the same one
    run twice) go to different folders.
    """
    base = Path(base)
    k = 1
    while True:
        path = base if k == 1 else base.with_name(f"{base.name}_{k}")
        try:
            path.mkdir(parents=True)  # claimed: a run started at the same time takes the next one
            return path
        except FileExistsError:
            if path.is_dir() and not any(path.iterdir()):
                return path
        except OSError as exc:
            raise OutputError(
                f"{path}: cannot create the folder ({exc.strerror}); give --out a writable path"
            ) from None
        k += 1
