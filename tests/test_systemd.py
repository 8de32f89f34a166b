"""The shipped unit: `systemd-analyze verify` is clean and its exposure is at most 2.0."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "madrc-offboard.service"


@pytest.fixture
def unit(tmp_path):
    """The unit as installed from this checkout: ExecStart must name a real executable."""
    assert shutil.which("systemd-analyze"), "systemd-analyze is needed (.ci/run installs systemd)"
    rendered = tmp_path / UNIT.name
    rendered.write_text(UNIT.read_text().replace("/opt/madrc-offboard", str(ROOT)))
    assert (ROOT / ".venv" / "bin" / "madrc-offboard").exists()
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
    # the control loops real-time: a priority the daemon keeps (scheduling.take_realtime)
    assert "CPUSchedulingPolicy=rr" in text
    assert 1 <= int(re.search(r"CPUSchedulingPriority=(\d+)", text).group(1)) <= 99
    stop = int(re.search(r"TimeoutStopSec=(\d+)", text).group(1))
    from madrc_offboard.config import Config

    assert stop > Config().safety.shutdown_s  # above the landing bound
