"""The command line as a user meets it: a real subprocess, exit codes, one-line errors."""

import subprocess
import sys

from madrc_offboard import __version__


def _run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "madrc_offboard", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def test_version():
    result = _run("--version")
    assert result.returncode == 0 and __version__ in result.stdout


def test_bad_config_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("limits:\n  tilt_max_deg: 120\n")
    result = _run("study", "--config", str(bad), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert f"{bad}:2: limits.tilt_max_deg = 120" in lines[0] and "allowed range" in lines[0]
    assert not (tmp_path / "out").exists()


def test_unknown_command_is_refused():
    assert _run("hover").returncode == 2
