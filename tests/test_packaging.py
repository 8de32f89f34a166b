"""The built wheel carries the packaged configuration (a deployed service has no checkout)."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_configs(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--quiet",
            "--no-deps",
            str(ROOT),
            "-w",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "BuildBackendWarning" not in result.stderr and "DeprecationWarning" not in result.stderr
    (wheel,) = tmp_path.glob("madrc_offboard-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        for name in ("default.yaml", "paper-simulation.yaml", "paper-experiment.yaml"):
            shipped = archive.read(f"madrc_offboard/configs/{name}").decode()
            assert shipped == (ROOT / "config" / name).read_text()
    assert "sim_bridge/plant.py" in names
    assert any(n.endswith("entry_points.txt") for n in names)
