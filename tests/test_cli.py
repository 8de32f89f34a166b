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


def _last_line(result) -> str:
    return result.stderr.strip().splitlines()[-1]


def test_a_connection_that_cannot_be_opened_is_bad_input(tmp_path):
    """No traceback: one line naming the connection field, exit 2 (before the fix, `fly`
    died of an uncaught LinkError)."""
    mission = tmp_path / "hop.yaml"
    mission.write_text("takeoff_altitude: 1.0\nsegments:\n  - hold: {duration: 1.0}\n")
    fly = _run("fly", "--mission", str(mission), "--connect", "udpin:no-such-host.invalid:5")
    assert fly.returncode == 2, fly.stderr
    assert "Traceback" not in fly.stderr
    assert "--connect = 'udpin:no-such-host.invalid:5': cannot open" in _last_line(fly)
    config = tmp_path / "daemon.yaml"
    config.write_text(
        f"service: {{control_socket: {tmp_path / 'control.sock'}, log_dir: {tmp_path}}}\n"
        "vehicles:\n  - {name: alpha, connect: 'udpin:no-such-host.invalid:5'}\n"
    )
    serve = _run("serve", "--config", str(config))
    assert serve.returncode == 2, serve.stderr
    assert "Traceback" not in serve.stderr
    assert "vehicles[0].connect = 'udpin:no-such-host.invalid:5': cannot open" in _last_line(serve)


def test_the_parser_does_not_load_the_emulator():
    """`kill` is an emergency command: building the parser must not import numpy or
    pymavlink (the emulator's flags did, and cost every command ~0.2 s)."""
    probe = (
        "import sys; from madrc_offboard.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('numpy', 'pymavlink') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
