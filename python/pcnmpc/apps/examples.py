"""``pcnmpc examples``: what ships with the package (scenarios, sweeps, platforms, scripts), and a
copy of it to start from (``--copy DIR``)."""

from __future__ import annotations

import shutil
from pathlib import Path

from ..errors import PcnmpcError
from ..resources import examples_dir, list_examples, models_dir

__all__ = ["copy_examples", "format_examples"]

_HEADINGS = {
    "scenarios": "scenarios (pcnmpc run NAME)",
    "sweeps": "sweeps (pcnmpc sweep NAME)",
    "platforms": "platforms (platform: NAME in a scenario; pcnmpc validate NAME)",
    "scripts": "scripts (pcnmpc examples --copy DIR, then python DIR/examples/SCRIPT)",
}


def _what(text: str, width: int = 78) -> str:
    """The first line of the file's own description, cut at a word to ``width`` characters."""
    text = text.strip()
    if len(text) <= width:
        return text
    return text[: width - 3].rsplit(" ", 1)[0].rstrip(",;:") + "..."


def format_examples() -> str:
    lines = []
    for kind, items in list_examples().items():
        lines.append(_HEADINGS[kind] + ":")
        name_w = max((len(n) for n, _, _ in items), default=0)
        for name, _, what in items:
            lines.append(f"  {name:{name_w}s}  {_what(what)}")
    lines.append(f"files: {examples_dir()} and {models_dir()}")
    return "\n".join(lines)


def _bundled_files() -> list[tuple[Path, Path]]:
    """(source, path relative to the copy) of every bundled file: ``examples/`` and ``models/`` side
    by side, as in the source tree, so the relative paths inside the files hold."""
    pairs = []
    for sub, root in (("examples", examples_dir()), ("models", models_dir())):
        for path in sorted(root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                pairs.append((path, Path(sub) / path.relative_to(root)))
    return pairs


def copy_examples(dest: str | Path) -> list[Path]:
    """Copy the bundled examples and platforms into ``dest/examples`` and ``dest/models``.

    Never overwrites: if any of the files exists already, nothing is copied and a
    :class:`~pcnmpc.errors.PcnmpcError` names it. Returns the copied paths.
    """
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise PcnmpcError(f"--copy {dest}: exists and is not a folder; give a folder path")
    pairs = _bundled_files()
    taken = [rel for _, rel in pairs if (dest / rel).exists()]
    if taken:
        more = f" and {len(taken) - 1} more" if len(taken) > 1 else ""
        raise PcnmpcError(
            f"--copy {dest}: {dest / taken[0]}{more} exist already; nothing copied (choose an "
            f"empty or new folder)"
        )
    copied = []
    try:
        for src, rel in pairs:
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
            copied.append(target)
    except OSError as exc:
        raise PcnmpcError(
            f"--copy {dest}: cannot write {exc.filename or dest} ({exc.strerror})"
        ) from None
    return copied
