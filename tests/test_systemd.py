"""The shipped units — the daemon's, alone and with its realtime drop-in, and the one that
holds the CPUs' wake-up latency for it: `systemd-analyze verify` is clean and each one's
exposure is at most 2.0."""

import os
import re
import shlex
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "madrc-offboard.service"
DROP_IN = ROOT / "systemd" / "realtime.conf"
LATENCY_UNIT = ROOT / "systemd" / "madrc-offboard-cpu-latency.service"


@pytest.fixture(params=["unit", "with the realtime drop-in", "the cpu latency unit"])
def unit(tmp_path, request):
    """The unit as installed from this checkout: ExecStart must name a real executable."""
    assert shutil.which("systemd-analyze"), "systemd-analyze is needed (.ci/run installs systemd)"
    rendered = tmp_path / UNIT.name
    rendered.write_text(UNIT.read_text().replace("/opt/madrc-offboard", str(ROOT)))
    assert (ROOT / ".venv" / "bin" / "madrc-offboard").exists()
    if request.param == "the cpu latency unit":  # beside the daemon's, which it binds to
        shutil.copy(LATENCY_UNIT, tmp_path)
        return tmp_path / LATENCY_UNIT.name
    if request.param == "with the realtime drop-in":
        # as installed: <unit>.d/ beside it, read by both tools
        drop_ins = tmp_path / f"{UNIT.name}.d"
        drop_ins.mkdir()
        shutil.copy(DROP_IN, drop_ins / DROP_IN.name)
    return rendered


def test_verify_is_clean(unit):
    result = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and result.stderr.strip() == "", result.stderr


def test_security_exposure_at_most_2(unit):
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout)
    assert match, result.stdout[-500:] + result.stderr
    print(f"exposure {match.group(1)}")
    assert float(match.group(1)) <= 2.0


def test_the_realtime_drop_in_is_read_with_the_unit(tmp_path):
    """A drop-in beside the rendered unit is read (a wrong key in it is reported), so the
    verification with it is of it; and it asks for a priority the daemon keeps."""
    text = DROP_IN.read_text()
    assert "CPUSchedulingPolicy=rr" in text
    assert 1 <= int(re.search(r"CPUSchedulingPriority=(\d+)", text).group(1)) <= 99
    rendered = tmp_path / UNIT.name
    rendered.write_text(UNIT.read_text().replace("/opt/madrc-offboard", str(ROOT)))
    (tmp_path / f"{UNIT.name}.d").mkdir()
    (tmp_path / f"{UNIT.name}.d" / DROP_IN.name).write_text(text + "NoSuchKey=1\n")
    result = subprocess.run(
        ["systemd-analyze", "verify", str(rendered)], capture_output=True, text=True, timeout=60
    )
    assert "NoSuchKey" in result.stderr, result.stderr


def test_the_unit_keeps_the_contract():
    text = UNIT.read_text()
    for line in (
        "Type=notify",
        "Restart=on-failure",
        "RuntimeDirectory=madrc-offboard",
        "StateDirectory=madrc-offboard",
        "WatchdogSec=",
    ):
        assert line in text
    stop = int(re.search(r"TimeoutStopSec=(\d+)", text).group(1))
    from madrc_offboard.config import Config

    assert stop > Config().safety.shutdown_s  # above the landing bound


# --- madrc-offboard-cpu-latency.service: the daemon's PM QoS request, held for it ------


def test_the_cpu_latency_unit_comes_and_goes_with_the_daemon():
    text = LATENCY_UNIT.read_text()
    assert f"BindsTo={UNIT.name}" in text  # stopped with it
    assert f"WantedBy={UNIT.name}" in text  # started with it, once enabled
    assert "DeviceAllow=/dev/cpu_dma_latency w" in text


@pytest.mark.skipif(
    not os.access("/dev/cpu_dma_latency", os.W_OK),
    reason="this machine's user may not write /dev/cpu_dma_latency (root's, mode 0600)",
)
def test_the_cpu_latency_units_command_holds_0_until_it_is_stopped():
    from services import cpu_latency_released, cpu_latency_unheld

    from madrc_offboard import scheduling

    before = cpu_latency_unheld()
    command = re.search(r"^ExecStart=(.+)$", LATENCY_UNIT.read_text(), re.M).group(1)
    held = subprocess.Popen(shlex.split(command))  # systemd's quoting is the shell's here
    try:
        deadline = time.monotonic() + 10
        while scheduling.cpu_latency_limit() != 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        during = scheduling.cpu_latency_limit()
        assert held.poll() is None  # it goes on holding it
    finally:
        held.terminate()  # as `systemctl stop` does
        held.wait(timeout=10)
    assert during == 0
    assert cpu_latency_released(before) == before
