"""The CPU scheduling of the processes that fly vehicles (issue 9, ``service.realtime_priority``).

A fleet's samples arrive together, and a worker answers them one after another. Under
the kernel's default policy (SCHED_OTHER) it shares the cores with whatever else runs
— on the development machine the emulator's M vehicles, on a ground station a GCS, a
logger, a browser — and is held off a core for a time slice now and then: at M = 30
on two cores (bench_fleet, two runs each, same hour) the workers' batches took 8-16 ms
at p99 and 21-24 s of overrun in the flight; with SCHED_RR 10, 2.4-3.9 ms and none.
A real-time policy is what PX4 and ArduPilot take for their own loops on Linux.

SCHED_RR, not SCHED_FIFO: workers of equal priority on fewer cores take turns. With
SCHED_RESET_ON_FORK: what this process starts does not inherit it (each worker takes it
itself, from its configuration). The kernel's real-time throttling
(/proc/sys/kernel/sched_rt_runtime_us, 95 % by default) leaves the rest of the machine
a share should a loop of ours never block.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace

import structlog

log = structlog.get_logger("madrc_offboard")

POLICY = os.SCHED_RR
NAMES = {
    os.SCHED_OTHER: "other",
    os.SCHED_FIFO: "fifo",
    os.SCHED_RR: "rr",
    getattr(os, "SCHED_BATCH", -1): "batch",
    getattr(os, "SCHED_IDLE", -2): "idle",
}
REALTIME = ("fifo", "rr")
_refused: str | None = None  # this process's priority asked and refused (``take``)


@dataclass(frozen=True)
class Scheduling:
    """A process's CPU scheduling: its policy, its real-time priority (0 for the others),
    and why the priority asked for was not given (None if it was, or none was asked)."""

    policy: str
    priority: int
    refused: str | None = None

    def __str__(self) -> str:
        text = f"{self.policy} {self.priority}" if self.policy in REALTIME else self.policy
        return text + (f" ({self.refused})" if self.refused else "")


def current(pid: int = 0) -> Scheduling:
    """The scheduling the kernel gives process ``pid`` (0: this one) now."""
    policy = os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    return Scheduling(NAMES.get(policy, str(policy)), os.sched_getparam(pid).sched_priority)


def take_realtime(priority: int) -> Scheduling:
    """SCHED_RR at ``priority`` (1-99) for this process; 0 leaves it as it was started
    (normal, or what its systemd unit's CPUSchedulingPolicy= gave it). A real-time policy
    already given at ``priority`` or above is kept as it is: a unit whose system call
    filter refuses sched_setscheduler still gets the priority it set.

    Refused (no CAP_SYS_NICE and an RLIMIT_RTPRIO below ``priority``; a cgroup with no
    real-time runtime), the process runs on as it was, and ``refused`` says why: flying
    under SCHED_OTHER is slower to answer a burst, not unsafe — the tick budget measures
    what it answers and refuses take-offs past it."""
    now = current()
    if priority == 0 or (now.policy in REALTIME and now.priority >= priority):
        return now
    flags = getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, POLICY | flags, os.sched_param(priority))
    except OSError as error:
        return Scheduling(
            now.policy,
            now.priority,
            f"service.realtime_priority {priority} refused: {error.strerror}; it needs "
            f"CAP_SYS_NICE or an RLIMIT_RTPRIO of {priority} or more (LimitRTPRIO= in a "
            "systemd unit, or CPUSchedulingPolicy=rr there)",
        )
    return current()


def take(priority: int) -> Scheduling:
    """``take_realtime`` for this process, said in its log (``realtime`` or, refused,
    ``realtime_refused``) and kept for its ``status``."""
    global _refused
    taken = take_realtime(priority)
    _refused = taken.refused
    if taken.refused:
        log.warning("realtime_refused", why=taken.refused, scheduling=str(taken))
    elif priority:
        log.info("realtime", scheduling=str(taken))
    return taken


def status() -> str:
    """This process's scheduling as ``status`` shows it: "rr 10", or "other (why the
    priority asked was refused)"."""
    return str(replace(current(), refused=_refused))
