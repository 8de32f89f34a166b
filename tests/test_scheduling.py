"""service.realtime_priority (issue 9): the processes that fly vehicles take SCHED_RR, each
its own, or say why they could not. Real processes and the kernel's own answer
(sched_getscheduler), no stand-ins."""

import subprocess
import sys
import textwrap

import pytest
from services import Daemon

from madrc_offboard import scheduling
from madrc_offboard.demo import free_udp_ports

PRIORITY = 3


def _may_take_realtime() -> bool:
    """Whether a process of this user may take SCHED_RR PRIORITY here, asked of the
    kernel in a child (root in a container may lack CAP_SYS_NICE)."""
    code = f"import os; os.sched_setscheduler(0, os.SCHED_RR, os.sched_param({PRIORITY}))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


needs_realtime = pytest.mark.skipif(
    not _may_take_realtime(),
    reason="this machine's user may not take a real-time priority (no CAP_SYS_NICE, no "
    "RLIMIT_RTPRIO)",
)


def _python(code: str) -> str:
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr


def test_priority_0_leaves_the_scheduling_as_it_was_started():
    before = scheduling.current()
    assert scheduling.take_realtime(0) == before
    assert scheduling.current() == before


@needs_realtime
def test_a_priority_is_taken_by_the_process_and_not_passed_on_to_what_it_starts():
    out = _python(
        f"""
        import subprocess, sys
        from madrc_offboard import scheduling
        print("taken", scheduling.take_realtime({PRIORITY}))
        print("kernel", scheduling.current())
        child = [sys.executable, "-c",
                 "from madrc_offboard import scheduling; print(scheduling.current())"]
        print("child", subprocess.run(child, capture_output=True, text=True).stdout.strip())
        """
    )
    assert f"taken rr {PRIORITY}\n" in out, out
    assert f"kernel rr {PRIORITY}\n" in out, out
    assert "child other\n" in out, out  # SCHED_RESET_ON_FORK


def test_a_priority_refused_is_said_and_the_process_runs_on_as_it_was():
    # a user who may not: no real-time limit, and not root (root may whatever its limits)
    out = _python(
        f"""
        import os, resource
        from madrc_offboard import logs, scheduling
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        if os.geteuid() == 0:
            os.setgid(65534)
            os.setuid(65534)
        logs.configure()
        taken = scheduling.take({PRIORITY})
        print("taken", taken.policy, taken.priority)
        print("status", scheduling.status())
        """
    )
    assert "taken other 0\n" in out, out
    assert f"status other (service.realtime_priority {PRIORITY} refused: " in out, out
    assert "Operation not permitted" in out and "LimitRTPRIO=" in out, out
    assert "realtime_refused" in out, out  # the warning in its log


@needs_realtime
def test_every_worker_of_the_daemon_takes_the_priority_itself(tmp_path):
    base = free_udp_ports(2)
    daemon = Daemon(
        tmp_path,
        {"v1": base, "v2": base + 1},
        clock="realtime",
        service=f"workers: 2, realtime_priority: {PRIORITY}",
    ).start(timeout_s=60)
    try:
        workers = daemon.status()["service"]["workers"]
        # as the kernel has them, not only as they say
        policies = {w["pid"]: scheduling.current(w["pid"]) for w in workers}
        daemon_own = scheduling.current(daemon.process.pid)
    finally:
        daemon.stop()
    assert [w["scheduling"] for w in workers] == [f"rr {PRIORITY}"] * 2, workers
    assert all(str(p) == f"rr {PRIORITY}" for p in policies.values()), policies
    assert str(daemon_own) == f"rr {PRIORITY}"
