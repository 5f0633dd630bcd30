"""A compiled model's kernels, compiled once per machine and loaded by every process after.

numba caches a function on disk only if no argument is another jitted function, so the
search cannot take the model's step as an argument and be cached. Instead every step
kernel gets its own copy of :mod:`._stepped` (the kernels that call the step, with
``step`` a global bound to this kernel), written once to the cache directory; numba's
``cache=True`` then keeps the copy's compiled code beside it, and the next process with
the same model loads it (a few milliseconds) instead of compiling (seconds).

The copy's file name is a hash of everything its code depends on: this package's sources,
the step kernel's source file, the files of the jitted functions it calls, the values it
closes over, and the numba and Python versions. A changed source makes a new copy and a
new compile, never a stale load. (As with numba's own cache, a global *value* changed at
run time after import is not seen.)

The cache directory is ``$ANYTIME_MCTS_CACHE_DIR``, else ``$XDG_CACHE_HOME/anytime-mcts``,
else ``~/.cache/anytime-mcts``; where it cannot be written, a temporary one is used for the
process and removed at exit. Processes that need the same kernel at the same time take
turns (a file lock): one compiles, the others load what it saved.

A first compile is announced on the logger ``anytime_mcts.compile`` (INFO, with
``record.compile`` "start" and then "end"); the command line and the runtime's workers
show it as a line on standard error.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.util
import inspect
import logging
import marshal
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
import numpy as np
from numba.core.registry import CPUDispatcher

from ._errors import ConfigError

log = logging.getLogger("anytime_mcts.compile")

_TEMPLATE = Path(__file__).with_name("_stepped.py")
_KEEP = 3  # copies of one step kernel kept in the cache (the newest), for other checkouts
_pending: dict[str, Any] = {}  # module name -> the step kernel of the copy being loaded
_copies: dict[Any, ModuleType] = {}  # step kernel -> its loaded copy, in this process
_scratch: tempfile.TemporaryDirectory[str] | None = None


def bound_step(module: str) -> Any:
    """The step kernel of the copy of :mod:`._stepped` named ``module``, being loaded."""
    step = _pending.get(module)
    if step is None:
        raise ConfigError(
            "anytime_mcts._stepped is the template of a model's kernels, not a module to "
            "import: use anytime_mcts._kernels.specialise(step_kernel)"
        )
    return step


def specialise(step: Any) -> ModuleType:
    """The copy of :mod:`._stepped` whose kernels call ``step`` (made on first use; two
    threads that ask at once may each load it, and one copy is kept)."""
    if not isinstance(step, CPUDispatcher):
        hint = ""
        if isinstance(getattr(step, "__func__", None), CPUDispatcher):  # a class attribute
            hint = ": a jitted function set on a class binds as a method; use staticmethod()"
        raise ConfigError(
            f"a step_kernel must be an @numba.njit function, got {type(step).__name__} "
            f"{step!r}{hint}"
        )
    module = _copies.get(step)
    if module is None:
        path = _copy_for(step)
        name = "anytime_mcts_kernels." + path.stem
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        loaded = importlib.util.module_from_spec(spec)
        _pending[name] = step
        try:
            spec.loader.exec_module(loaded)
        finally:
            _pending.pop(name, None)
        module = _copies.setdefault(step, loaded)
        sys.modules.setdefault(name, module)
    return module


def compiled_entry(kernel: Any, args: tuple[Any, ...], what: str) -> Any:
    """The compiled function that ``kernel(*args)`` dispatches to, to call directly; from
    the disk cache when this machine compiled it before, else compiled now (announced as
    the compile of ``what``, "the search for Pendulum-v1") and saved.

    numba's dispatch types every argument on every call (a few microseconds a call, a few
    percent of a 64-simulation chunk): callers look the entry up once and pass arguments of
    the same types ever after (arrays of the same dtype, rank and layout).
    """
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    if sig in kernel.overloads:  # this process has it
        return kernel.overloads[sig].entry_point
    source = Path(inspect.getfile(kernel.py_func))
    tag = hashlib.sha256(f"{kernel.__name__}{sig}".encode()).hexdigest()[:16]
    marker = source.with_name(f"{source.stem}.{tag}.ok")
    with _file_lock(source.with_suffix(".lock")):
        announced = not marker.exists()
        if announced:
            log.info("compiling %s, once per machine", what, extra={"compile": "start"})
        entry = kernel.compile(sig)
        if announced:  # compiled, or loaded after all (compiled as a callee of another)
            hit = kernel.stats.cache_hits.get(sig)
            log.info("loaded %s" if hit else "compiled %s", what, extra={"compile": "end"})
        with contextlib.suppress(OSError):
            marker.touch()
    return entry


# -- the copies -------------------------------------------------------------------------------


def cache_dir() -> Path:
    """Where the copies (and numba's code for them) are kept; made if missing."""
    global _scratch
    env = os.environ.get("ANYTIME_MCTS_CACHE_DIR")
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(env) if env else Path(xdg) / "anytime-mcts" if xdg else None
    if base is None:
        base = Path.home() / ".cache" / "anytime-mcts"
    path = base / "kernels"
    try:
        path.mkdir(parents=True, exist_ok=True)
        if os.access(path, os.W_OK):
            return path
    except OSError:
        pass
    if _scratch is None:  # removed when the process exits
        _scratch = tempfile.TemporaryDirectory(prefix="anytime-mcts-kernels-")
    return Path(_scratch.name)


def _copy_for(step: Any) -> Path:
    """The copy's file for ``step``, written if missing (atomically: a link, never a
    rewrite, so numba's cache index, stamped with the file's time, stays valid)."""
    slug = re.sub(r"\W", "_", step.py_func.__qualname__)[:48]
    digest = hashlib.sha256()
    digest.update(_package_digest())
    for part in _function_key(step, set()):
        digest.update(part)
    folder = cache_dir()
    path = folder / f"{slug}_{digest.hexdigest()[:24]}.py"
    if path.exists():
        return path
    header = (
        f"# Made by anytime_mcts._kernels for the step kernel {step.py_func.__module__}."
        f"{step.py_func.__qualname__}: a copy of anytime_mcts/_stepped.py. Safe to delete.\n"
    )
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    try:
        os.chmod(tmp, 0o644)  # mkstemp's 0600: other users may read what they could make
        with os.fdopen(fd, "w") as out:
            out.write(header + _TEMPLATE.read_text())
        with contextlib.suppress(FileExistsError):
            os.link(tmp, path)
    finally:
        os.unlink(tmp)
    _prune(folder, slug)
    return path


def _prune(folder: Path, slug: str) -> None:
    """Remove all but the newest copies of one step kernel (and their compiled code)."""
    pattern = re.compile(re.escape(slug) + r"_[0-9a-f]{24}$")
    copies = [p for p in folder.glob(f"{slug}_*.py") if pattern.match(p.stem)]
    copies.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for old in copies[_KEEP:]:
        for f in [old, *folder.glob(f"{old.stem}.*"), *folder.glob(f"__pycache__/{old.stem}.*")]:
            with contextlib.suppress(OSError):
                f.unlink()


@functools.cache
def _package_digest() -> bytes:
    """The sources of this package's modules (the kernels a copy calls among them), and
    the versions that compiled code depends on."""
    digest = hashlib.sha256(f"{sys.version} {numba.__version__} {np.__version__}".encode())
    for source in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(source.name.encode() + source.read_bytes())
    return digest.digest()


def _function_key(fn: Any, seen: set[int]) -> Iterator[bytes]:
    """What the compiled code of the jitted ``fn`` depends on: its name, its source file
    (or its code), the values it closes over, and the same for the jitted functions it
    calls as globals or closure values."""
    if id(fn) in seen:
        return
    seen.add(id(fn))
    py = fn.py_func
    yield f"{py.__module__}.{py.__qualname__} {sorted(fn.targetoptions.items())}".encode()
    try:
        yield Path(inspect.getfile(py)).read_bytes()
    except (OSError, TypeError):  # defined in a REPL or by exec: its code is what there is
        yield marshal.dumps(py.__code__)
    called = [py.__globals__.get(name) for name in py.__code__.co_names]
    for cell in py.__closure__ or ():
        value = cell.cell_contents
        if isinstance(value, CPUDispatcher):
            called.append(value)
        elif isinstance(value, np.ndarray):
            yield f"{value.dtype}{value.shape}".encode() + value.tobytes()
        else:
            yield repr(value).encode()
    for value in called:
        if isinstance(value, CPUDispatcher):
            yield from _function_key(value, seen)


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (made if missing) across processes."""
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
