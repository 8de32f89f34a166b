"""service.realtime_priority and service.cpu_latency_us (issue 9): the processes that fly
vehicles take SCHED_RR, each its own, and the daemon holds the CPUs' wake-up latency; or
they say why they could not. Real processes and the kernel's own answer
(sched_getscheduler, /dev/cpu_dma_latency's limit, /proc's open files), no stand-ins."""

import os
import subprocess
import sys
import textwrap

import pytest
from services import Daemon, cpu_latency_holders, cpu_latency_released, cpu_latency_unheld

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


# --- the CPUs' wake-up latency (service.cpu_latency_us) --------------------------------


def _may_hold_cpu_latency() -> bool:
    return os.access(scheduling.CPU_LATENCY, os.W_OK)


needs_cpu_latency = pytest.mark.skipif(
    not _may_hold_cpu_latency(),
    reason=f"this machine's user may not write {scheduling.CPU_LATENCY} (root's, mode 0600)",
)


def test_a_latency_not_asked_holds_nothing():
    assert str(scheduling.hold_cpu_latency(scheduling.NOT_ASKED)) == "not asked"
    assert os.getpid() not in cpu_latency_holders()


@needs_cpu_latency
def test_a_latency_held_is_the_kernels_while_the_process_lives_and_no_longer():
    before = cpu_latency_unheld()
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from madrc_offboard import logs, scheduling\n"
            "logs.configure()\n"
            "scheduling.take(0, 0)\n"
            "print(scheduling.cpu_latency_status(), flush=True)\n"
            "time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        said = child.stdout.readline().strip()
        held = scheduling.cpu_latency_limit()  # as the kernel has it, not as it says
        holders = cpu_latency_holders()
    finally:
        child.kill()
        log = child.communicate()[1]
    assert said == "0 µs asked, 0 µs kept", said + log
    assert held == 0
    assert child.pid in holders, holders
    assert "cpu_latency" in log and '"limit_us": 0' in log, log
    assert cpu_latency_released(before) == before  # the request went with the process


@pytest.mark.skipif(
    os.geteuid() != 0 and _may_hold_cpu_latency(),
    reason=f"this user may write {scheduling.CPU_LATENCY} and is not root: nothing refuses it",
)
def test_a_latency_refused_is_said_and_the_process_runs_on():
    out = _python(
        """
        import os
        from madrc_offboard import logs, scheduling
        if os.geteuid() == 0:  # the device is root's, mode 0600: nobody may not write it
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
        logs.configure()
        taken = scheduling.take(0, 0)
        print("taken", taken.policy)
        print("status", scheduling.cpu_latency_status())
        """
    )
    assert f"status not held (service.cpu_latency_us 0: {scheduling.CPU_LATENCY}: " in out, out
    assert "systemd/madrc-offboard-cpu-latency.service" in out, out
    assert "cpu_latency_refused" in out, out  # the warning in its log
    assert "taken other" in out, out


@needs_cpu_latency
def test_the_daemon_holds_the_latency_itself_and_its_workers_do_not(tmp_path):
    before = cpu_latency_unheld()
    base = free_udp_ports(2)
    daemon = Daemon(
        tmp_path,
        {"v1": base, "v2": base + 1},
        clock="realtime",
        service="workers: 2, cpu_latency_us: 0",
    ).start(timeout_s=60)
    try:
        service = daemon.status()["service"]
        held = scheduling.cpu_latency_limit()
        holders = cpu_latency_holders()
        human = daemon.cli("status").stdout
    finally:
        daemon.stop()
    assert service["cpu_latency"] == "0 µs asked, 0 µs kept", service
    assert "; CPUs' wake-up latency: 0 µs asked, 0 µs kept)" in human.splitlines()[0], human
    assert held == 0
    assert daemon.process.pid in holders, holders
    assert not holders & {w["pid"] for w in service["workers"]}, (holders, service["workers"])
    assert cpu_latency_released(before) == before
