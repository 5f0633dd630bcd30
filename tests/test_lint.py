"""ruff and mypy, as configured in pyproject.toml, stay clean."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True)


def test_ruff_is_clean():
    proc = _run("ruff", "check", ".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_mypy_is_clean():
    proc = _run("mypy")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_docs_layout_names_every_module():
    text = (ROOT / "docs" / "layout.md").read_text()
    missing = [
        str(p.relative_to(ROOT))
        for package in ("anytime_mcts", "plants", "clocks")
        for p in sorted((ROOT / package).rglob("*.py"))
        if p.stem != "__init__" and f"`{p.stem}`" not in text
    ]
    assert not missing, f"docs/layout.md does not name {missing}"
