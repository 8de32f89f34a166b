"""The shipped unit, alone and with its realtime drop-in: `systemd-analyze verify` is clean
and its exposure is at most 2.0."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "madrc-offboard.service"
DROP_IN = ROOT / "systemd" / "realtime.conf"


@pytest.fixture(params=["unit", "with the realtime drop-in"])
def unit(tmp_path, request):
    """The unit as installed from this checkout: ExecStart must name a real executable."""
    assert shutil.which("systemd-analyze"), "systemd-analyze is needed (.ci/run installs systemd)"
    rendered = tmp_path / UNIT.name
    rendered.write_text(UNIT.read_text().replace("/opt/madrc-offboard", str(ROOT)))
    assert (ROOT / ".venv" / "bin" / "madrc-offboard").exists()
    if request.param != "unit":  # as installed: <unit>.d/ beside it, read by both tools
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
