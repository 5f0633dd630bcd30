"""The results' CSV: the columns, the rows a sweep has done, each finished cell appended at
once, and where the numbers came from."""

from __future__ import annotations

import csv
import functools
import io
import os
import pathlib
from typing import Any

from .presets import row_key

COLUMNS = [
    "experiment",
    "env",
    "planner",
    "budget",
    "seed",
    "return",
    "steps",
    "decisions",
    "terminated",
    "corrections",
    "misses",
    "tau_hist",
    "seconds",
    "seconds_per_step",
    "planners",
    "commit",
    "date",
]
# The columns that differ between machines and runs of the same cells.
TIMING = {"seconds", "seconds_per_step", "commit", "date"}


ROBUST_COLUMNS = [*COLUMNS, "clock", "preemptions"]
# What the rows of a CSV written before a column was added hold in it: one planner, and an
# unknown commit and date.
BEFORE = {"planners": 1, "commit": "", "date": ""}


def provenance() -> dict[str, str]:
    """The code a sweep runs and when: the clone's commit (``+`` after it when the tree
    has changes; the package's version where it is not a clone) and today's date (UTC)."""
    import datetime
    import subprocess

    here = pathlib.Path(__file__).resolve().parent
    try:
        git = ["git", "-C", str(here)]
        run = functools.partial(subprocess.run, capture_output=True, text=True, check=True)
        commit = run([*git, "rev-parse", "--short", "HEAD"]).stdout.strip()
        dirty = run([*git, "status", "--porcelain", "--untracked-files=no"]).stdout.strip()
        commit += "+" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        from importlib.metadata import version

        commit = f"v{version('anytime-mcts')}"
    return {"commit": commit, "date": datetime.datetime.now(datetime.UTC).date().isoformat()}


class ResultsFile:
    """The sweep's CSV: read what is done, append each finished cell at once (fsync'd)."""

    def __init__(self, path: pathlib.Path, columns: list[str] | None = None) -> None:
        self.path = path
        self.columns = columns or COLUMNS

    def done(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if text and not text.endswith("\n"):  # an interrupted write: drop the partial line
            text = text[: text.rfind("\n") + 1]
            self.path.write_text(text)
        reader = csv.DictReader(text.splitlines())
        rows = [_typed(r) for r in reader]
        missing = {k: v for k, v in BEFORE.items() if k not in (reader.fieldnames or [k])}
        if missing:
            # Written before the columns: rewritten with them (whole, then renamed over the
            # old file, so that a kill midway loses nothing), so that new rows line up.
            for r in rows:
                r.update(missing)
            out = io.StringIO()
            writer = csv.DictWriter(out, fieldnames=self.columns, lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            tmp = self.path.with_name(self.path.name + ".tmp")
            with open(tmp, "w", newline="") as f:
                f.write(out.getvalue())
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        return rows

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, lineterminator="\n")
            if new:
                writer.writeheader()
            writer.writerow(row)
            f.flush()
            os.fsync(f.fileno())


def _typed(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(row)
    for k in ("budget", "seed", "steps", "decisions", "terminated", "corrections", "misses"):
        out[k] = int(row[k])
    if row.get("planners"):
        out["planners"] = int(row["planners"])
    if "preemptions" in row:
        out["preemptions"] = int(row["preemptions"])
    for k in ("return", "seconds", "seconds_per_step"):
        out[k] = float(row[k])
    return out


# -- executors -----------------------------------------------------------------------------


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the timing columns, sorted: what two executors must agree on."""
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMING} for r in rows),
        key=row_key,
    )
