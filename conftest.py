"""The examples of README.md and docs/*.md, collected by Sybil as tests.

Each ```python block runs as a file of its own in a new interpreter, from the clone's
root, as a reader who saves it and runs ``python example.py`` would: no
``if __name__ == "__main__":`` guard, nothing shared with the blocks before it. Each
```sh block runs with bash, with ``.venv/bin`` first on ``PATH``. Both must exit 0 and leave
no shared memory behind. A block that cannot run on its own is marked in the page with
Sybil's ``<!-- skip: next "why" -->``.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile

import pytest
from sybil import Example, Sybil
from sybil.parsers.markdown import CodeBlockParser, SkipParser

ROOT = pathlib.Path(__file__).resolve().parent
TIMEOUT_S = 300


def _shm() -> set[str]:
    return {
        p.name for p in pathlib.Path("/dev/shm").iterdir() if p.name.startswith(("psm_", "sem.mp-"))
    }


def _run(argv: list[str], example: Example) -> str | None:
    env = {
        **os.environ,
        "PATH": f"{pathlib.Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
    }
    env.pop("PYTHONPATH", None)  # as a reader's shell has it
    before = _shm()
    proc = subprocess.run(
        argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
    )
    where = f"{pathlib.Path(example.path).relative_to(ROOT)}, line {example.line}"
    if proc.returncode != 0:
        output = proc.stdout[-2000:] + proc.stderr[-4000:]
        return f"the example at {where} exited with {proc.returncode}:\n{output}"
    left = _shm() - before
    if left:
        return f"the example at {where} left shared memory behind: {sorted(left)}"
    return None


def run_python(example: Example) -> str | None:
    with tempfile.TemporaryDirectory() as folder:
        script = pathlib.Path(folder) / "example.py"
        script.write_text(str(example.parsed))
        return _run([sys.executable, str(script)], example)


def run_sh(example: Example) -> str | None:
    return _run(["bash", "-euo", "pipefail", "-c", str(example.parsed)], example)


pytest_collect_file = Sybil(
    parsers=[
        CodeBlockParser(language="python", evaluator=run_python),
        CodeBlockParser(language="sh", evaluator=run_sh),
        SkipParser(),
    ],
    patterns=["README.md", "docs/*.md"],
    path=str(ROOT),
).pytest()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every example is a new interpreter, and most start worker processes on the real
    clock: they are in the whole suite, not the quick tier (``-m "not slow"``)."""
    for item in items:
        if item.path.suffix == ".md":
            item.add_marker(pytest.mark.slow)
