"""What a user can do about a busy machine: the cores the plant and the workers run on, and
the plant loop's priority (Linux; each refused change is one line naming what was asked).

- ``plant_cpus`` / ``worker_cpus``: ``os.sched_setaffinity`` of the plant's process and of
  every worker, so that a core is the plant loop's alone (``--plant-cpus 0 --worker-cpus 1``)
  or the workers keep off the cores another program uses.
- ``plant_nice``: the plant process's niceness (``os.setpriority``; below 0 needs root or
  ``CAP_SYS_NICE``). Workers keep the niceness the caller had: they are CPU-bound, and a
  higher priority for them would only take the core from everything else.
- ``realtime``: the plant process under ``SCHED_FIFO`` (priority 10; needs root,
  ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO``), with ``SCHED_RESET_ON_FORK`` so that no worker
  inherits it: the plant loop sleeps between ticks, so a real-time policy makes its wake-ups
  punctual without starving anything, which a spinning worker would.

The plant process gets back its affinity, niceness and policy when the runtime closes.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import resource
import signal
import sys
from dataclasses import dataclass

from .._errors import ConfigError

REALTIME_PRIORITY = 10  # SCHED_FIFO priority of the plant loop (1-99; the kernel's threads ~50)


def allowed_cpus() -> set[int]:
    """The CPUs this process may run on."""
    return set(os.sched_getaffinity(0))


def check_cpus(cpus: tuple[int, ...] | None, what: str) -> None:
    """A ConfigError unless ``cpus`` is None or a non-empty set of CPUs this process may use."""
    if cpus is None:
        return
    allowed = allowed_cpus()
    ints = isinstance(cpus, tuple | list) and all(
        isinstance(c, int) and not isinstance(c, bool) for c in cpus
    )
    if not ints or not cpus or not set(cpus) <= allowed:
        shown = ",".join(map(str, cpus)) if ints else repr(cpus)
        raise ConfigError(
            f"{what} is {shown or 'empty'}; allowed: CPUs of {_ranges(allowed)} (what this "
            "process may use)"
        )


@dataclass(slots=True)
class PlantPlacement:
    """The plant process's affinity, niceness and policy before the runtime changed them."""

    cpus: set[int]
    nice: int
    policy: int
    param: int

    @classmethod
    def apply(
        cls, cpus: tuple[int, ...] | None, nice: int | None, realtime: bool
    ) -> PlantPlacement:
        """Change the plant process as asked (nothing when nothing is asked); what it was
        before, to :meth:`restore`."""
        before = cls(allowed_cpus(), os.getpriority(os.PRIO_PROCESS, 0),
                     os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)  # fmt: skip
        try:
            if cpus is not None:
                check_cpus(cpus, "plant_cpus")
                os.sched_setaffinity(0, cpus)
            if nice is not None:
                _set_nice(nice, "plant_nice")
            if realtime:
                policy = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
                try:
                    os.sched_setscheduler(0, policy, os.sched_param(REALTIME_PRIORITY))
                except PermissionError:
                    raise ConfigError(
                        f"realtime was refused: SCHED_FIFO at priority {REALTIME_PRIORITY} "
                        "needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at least that; "
                        "allowed here: realtime off"
                    ) from None
        except BaseException:
            before.restore()
            raise
        return before

    def restore(self) -> None:
        """Back to what it was (lowering a priority is always allowed)."""
        if os.sched_getscheduler(0) != self.policy:
            os.sched_setscheduler(0, self.policy, os.sched_param(self.param))
        if os.getpriority(os.PRIO_PROCESS, 0) != self.nice:
            # (a niceness that was higher than the one asked for comes back only with the
            # right to raise a priority; without it the process stays as it is)
            with contextlib.suppress(PermissionError):
                os.setpriority(os.PRIO_PROCESS, 0, self.nice)
        if allowed_cpus() != self.cpus:
            os.sched_setaffinity(0, self.cpus)


def place_worker(cpus: tuple[int, ...] | None, nice: int) -> None:
    """In a worker: its CPUs, and the caller's niceness (a plant made nicer or less nice
    than the caller does not pass that on)."""
    if cpus is not None:
        os.sched_setaffinity(0, cpus)
    if os.getpriority(os.PRIO_PROCESS, 0) != nice:
        with contextlib.suppress(PermissionError):  # a higher priority without the right
            os.setpriority(os.PRIO_PROCESS, 0, nice)


def check_nice_right(nice: int, now: int, what: str) -> None:
    """A niceness below ``now`` is allowed to root (CAP_SYS_NICE) and down to
    ``20 - RLIMIT_NICE``; else one line that says so."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    if os.geteuid() == 0 or nice >= 20 - soft:
        return
    raise ConfigError(
        f"{what} {nice} was refused: a niceness below the caller's {now} needs root or "
        "CAP_SYS_NICE (or a higher RLIMIT_NICE); allowed without them: "
        f"{min(now, max(20 - soft, -20))} to 19"
    )


def _set_nice(nice: int, what: str) -> None:
    if isinstance(nice, bool) or not (isinstance(nice, int) and -20 <= nice <= 19):
        raise ConfigError(f"{what} is {nice!r}; allowed: an integer from -20 to 19")
    now = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        raise ConfigError(
            f"{what} {nice} was refused: a niceness below the process's {now} needs root or "
            f"CAP_SYS_NICE; allowed here: {now} to 19"
        ) from None


def _ranges(cpus: set[int]) -> str:
    """``{0, 1, 2, 5}`` as ``0-2,5``."""
    out: list[str] = []
    run: list[int] = []
    for c in sorted(cpus):
        if run and c == run[-1] + 1:
            run.append(c)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [c]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out)


def die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM to this process when its parent dies, however it
    dies (a worker's search loops also check the parent, the portable fallback). For a
    process of one's own beside the runtime's (a sweep's pool uses it)."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the call took effect
        raise SystemExit(0)


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
