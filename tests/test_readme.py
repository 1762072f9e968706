"""The README as a pip user meets it: build the wheel, install it into a fresh virtual environment,
then run every fenced ``python`` and ``bash``/``sh`` block of README.md, each from its own empty
temporary folder, with nothing of the source tree on the path. The README cannot drift again.

A block preceded by an HTML comment ``<!-- no-test: why -->`` (on the line just before its fence)
is not run: ``make test`` itself, ``pip install .`` (this test does the equivalent), long sweeps and
benchmarks. Blocks of other languages (``text``) are not run.

The wheel is built with ``pip wheel --no-build-isolation --no-deps`` (the build tools of the running
environment, ~3 minutes of 2 cores the first time; ``build/<wheel tag>`` keeps it incremental), or
taken from ``PCNMPC_TEST_WHEEL`` if set. The fresh environment has no pip and no packages of its
own: a ``.pth`` file points it at the running environment's site-packages for the dependencies, and
the wheel is installed into it with ``--no-deps`` (its own copy of pcnmpc comes first on the path).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

from conftest import ROOT

README = ROOT / "README.md"
NO_TEST = re.compile(r"<!--\s*no-test\b")
RUN_LANGS = {"python": "python", "py": "python", "bash": "bash", "sh": "bash", "shell": "bash"}


def readme_blocks(text: str) -> list[tuple[int, str, str, bool]]:
    """``(line, language, code, skipped)`` of every fenced block, in order."""
    lines = text.splitlines()
    blocks = []
    i = 0
    while i < len(lines):
        m = re.match(r"^(```+|~~~+)\s*([\w+-]*)", lines[i])
        if not m:
            i += 1
            continue
        fence, lang = m.group(1), m.group(2).lower()
        prev = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        start = i + 1
        i += 1
        while i < len(lines) and not lines[i].startswith(fence):
            i += 1
        blocks.append((start, lang, "\n".join(lines[start:i]) + "\n", bool(NO_TEST.search(prev))))
        i += 1
    return blocks


def test_readme_blocks_are_found():
    """The parser sees what a reader sees (this test runs without the wheel)."""
    blocks = readme_blocks(README.read_text())
    runnable = [b for b in blocks if b[1] in RUN_LANGS and not b[3]]
    assert sum(b[1] == "python" for b in runnable) >= 2
    assert sum(RUN_LANGS[b[1]] == "bash" for b in runnable) >= 1
    skipped = [b for b in blocks if b[3]]
    assert any("make test" in b[2] for b in skipped)
    for _, lang, code, skip in blocks:
        if lang in RUN_LANGS and not skip:
            assert "examples/" not in code.replace("mine/examples/", ""), (
                "a runnable block names a source-tree path; use a bundled name"
            )
    parsed = readme_blocks("x\n<!-- no-test: why -->\n```bash\nmake\n```\n```py\nprint(1)\n```\n")
    assert parsed == [(3, "bash", "make\n", True), (6, "py", "print(1)\n", False)]


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A fresh environment with the wheel installed; returns its ``bin`` folder."""
    if not (ROOT / "pyproject.toml").is_file():
        pytest.skip("not a source tree")
    work = tmp_path_factory.mktemp("readme_env")
    wheel_env = os.environ.get("PCNMPC_TEST_WHEEL")
    if wheel_env:
        wheel = Path(wheel_env)
    else:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "pip", "wheel", "--no-build-isolation", "--no-deps"]
            + ["--disable-pip-version-check", "-q", "-w", str(work / "dist"), str(ROOT)],
            check=True,
            timeout=1800,
        )
        print(f"wheel built in {time.perf_counter() - t0:.0f} s")
        wheel = next((work / "dist").glob("pcnmpc-*.whl"))
    env_dir = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True)
    py = env_dir / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (Path(site) / "_pcnmpc_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index"]
        # --ignore-installed: a pcnmpc seen through the .pth is neither reused nor uninstalled.
        + ["--ignore-installed", "--disable-pip-version-check", "-q", str(wheel)],
        check=True,
        timeout=600,
    )
    where = subprocess.run(
        [str(py), "-c", "import pcnmpc; print(pcnmpc.__file__)"],
        capture_output=True,
        text=True,
        check=True,
        env=_user_env(env_dir / "bin"),
        cwd=work,
    ).stdout.strip()
    assert where.startswith(site), f"pcnmpc imported from {where}, not from the fresh environment"
    return env_dir / "bin"


def _user_env(bin_dir: Path) -> dict[str, str]:
    """The environment of a user's shell: the fresh environment first on PATH, no PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(bin_dir.parent)
    return env


BLOCKS = [b for b in readme_blocks(README.read_text()) if b[1] in RUN_LANGS and not b[3]]


@pytest.mark.slow
@pytest.mark.parametrize("block", BLOCKS, ids=[f"line{b[0]}-{b[1]}" for b in BLOCKS])
def test_readme_block_runs_from_an_empty_folder(block, venv, tmp_path):
    line, lang, code, _ = block
    folder = tmp_path / "user"
    folder.mkdir()
    kind = RUN_LANGS[lang]
    script = tmp_path / ("block.py" if kind == "python" else "block.sh")
    script.write_text(code if kind == "python" else "set -euo pipefail\n" + code)
    cmd = [str(venv / "python"), str(script)] if kind == "python" else ["bash", str(script)]
    t0 = time.perf_counter()
    r = subprocess.run(
        cmd, cwd=folder, env=_user_env(venv), capture_output=True, text=True, timeout=1800
    )
    print(f"README.md line {line} ({lang}): {time.perf_counter() - t0:.1f} s\n{r.stdout[-2000:]}")
    assert r.returncode == 0, (
        f"README.md block at line {line} failed (exit {r.returncode}):\n{code}\n"
        f"--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"
    )
