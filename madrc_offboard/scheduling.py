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

The CPUs' wake-up latency (``service.cpu_latency_us``). Between two samples a worker
sleeps 19 ms, and an idle CPU halts: in a VM the hypervisor takes the halted vCPU off
its core, and on bare metal the CPU drops into a C-state. Whatever the tick then runs
starts cold. On the development machine (a Firecracker VM) one vehicle's float step
after a 20 ms sleep took 465-668 µs against 36-39 back to back; with /dev/cpu_dma_latency
held at 0 the idle CPUs poll instead, and the same step took 52-364 µs (two runs of
benchmarks/bench_wake.py, each with both tables). It is the kernel's PM QoS interface
(cyclictest, tuned's latency-performance profile): the request stands while the file
stays open, and costs the power of CPUs that never sleep. Only the daemon's own
process holds it (it is the machine's, not a process's); its workers do not inherit
the descriptor (PEP 446).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, replace
from pathlib import Path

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
CPU_LATENCY = Path("/dev/cpu_dma_latency")
NOT_ASKED = -1  # service.cpu_latency_us: leave the machine's idle states as they are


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


@dataclass(frozen=True)
class CpuLatency:
    """The CPUs' wake-up latency asked of the kernel (µs, NOT_ASKED for none), the limit
    it then keeps for the whole machine (µs, the smallest any process asks; None if not
    read), and why the request could not be made (None if it was, or none was asked)."""

    asked_us: int
    limit_us: int | None = None
    refused: str | None = None

    def __str__(self) -> str:
        if self.refused:
            return f"not held ({self.refused})"
        if self.asked_us == NOT_ASKED:
            return "not asked"
        kept = "not readable" if self.limit_us is None else f"{self.limit_us} µs"
        return f"{self.asked_us} µs asked, {kept} kept"


_cpu_latency = CpuLatency(NOT_ASKED)
_cpu_latency_fd: int | None = None  # open as long as the request is to stand


def cpu_latency_limit(device: Path = CPU_LATENCY) -> int | None:
    """The wake-up latency the kernel keeps now (µs; 2000000000: no limit), or None if
    the device cannot be read here."""
    try:
        with device.open("rb") as f:
            return struct.unpack("i", f.read(4))[0]
    except (OSError, struct.error):
        return None


def hold_cpu_latency(latency_us: int, device: Path = CPU_LATENCY) -> CpuLatency:
    """Ask the kernel to keep every CPU's wake-up latency at ``latency_us`` or less for
    as long as this process lives (PM QoS: the request is the open file, its value the
    32-bit number written to it). NOT_ASKED asks nothing (and drops a request made
    before); a second request replaces the first once it stands (refused, the first
    stands on).

    Refused (the device is root's, mode 0600; a unit's PrivateDevices= hides it), the
    process runs on as the machine idles, and ``refused`` says why: its ticks start
    colder, the tick budget measures them and refuses take-offs past it."""
    global _cpu_latency_fd
    if latency_us == NOT_ASKED:
        _release_cpu_latency()
        return CpuLatency(NOT_ASKED)
    fd = None
    try:
        fd = os.open(device, os.O_WRONLY)  # not inheritable: the workers hold nothing
        os.write(fd, struct.pack("i", latency_us))
    except OSError as error:
        if fd is not None:
            os.close(fd)
        return CpuLatency(
            latency_us,
            refused=f"service.cpu_latency_us {latency_us}: {device}: {error.strerror}; it "
            "needs root or write access to it (systemd/madrc-offboard-cpu-latency.service "
            "holds it for the unit)",
        )
    _release_cpu_latency()  # the new request stands first: no moment without one
    _cpu_latency_fd = fd
    return CpuLatency(latency_us, cpu_latency_limit(device))


def _release_cpu_latency() -> None:
    global _cpu_latency_fd
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)
        _cpu_latency_fd = None


def take(priority: int, cpu_latency_us: int = NOT_ASKED) -> Scheduling:
    """``take_realtime`` for this process, and ``hold_cpu_latency`` if ``cpu_latency_us``
    is asked (the daemon's own process, not its workers), each said in its log
    (``realtime``, ``cpu_latency``; refused, ``realtime_refused``, ``cpu_latency_refused``)
    and kept for ``status``."""
    global _refused, _cpu_latency
    taken = take_realtime(priority)
    _refused = taken.refused
    if taken.refused:
        log.warning("realtime_refused", why=taken.refused, scheduling=str(taken))
    elif priority:
        log.info("realtime", scheduling=str(taken))
    if cpu_latency_us != NOT_ASKED:
        _cpu_latency = hold_cpu_latency(cpu_latency_us)
        if _cpu_latency.refused:
            log.warning("cpu_latency_refused", why=_cpu_latency.refused)
        else:
            log.info("cpu_latency", asked_us=_cpu_latency.asked_us, limit_us=_cpu_latency.limit_us)
    return taken


def cpu_latency_status() -> str:
    """The daemon's wake-up latency request as ``status`` shows it: "0 µs asked, 0 µs
    kept", "not asked", or "not held (why)"."""
    return str(_cpu_latency)


def status() -> str:
    """This process's scheduling as ``status`` shows it: "rr 10", or "other (why the
    priority asked was refused)"."""
    return str(replace(current(), refused=_refused))
