# Sourced by scripts/demo and scripts/test: make .venv if missing and install the project.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [ ! -x .venv/bin/python ]; then
    "$py" -m venv .venv
fi
stamp=.venv/.installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e ".[test,ray,mujoco,web]"
    # Ahead of time: the search for the compiled models, once per machine (a minute on a
    # new one; later processes load it from the cache).
    .venv/bin/anytime-mcts compile
    touch "$stamp"
fi
export PATH="$root/.venv/bin:$PATH"
