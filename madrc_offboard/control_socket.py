"""The control socket: a Unix stream socket, mode 0660, one JSON object per line each way.

Requests: ``{"command": "status"}``, ``{"command": "takeoff", "altitude_m": 1.0}``,
``{"command": "mission_start", "mission": {...}}`` (a parsed mission, see
``mission.mission_to_json``), ``{"command": "mission_stop"}``, ``{"command": "land"}``,
``{"command": "kill"}``; any may carry ``"vehicle": NAME`` (default: every vehicle).
Answers: ``{"ok": true, ...}`` or ``{"ok": false, "error": "one line"}``.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

DEFAULT_DIRECTORY = Path("/run/madrc-offboard")
SOCKET_NAME = "control.sock"
MAX_REQUEST_BYTES = 1 << 20


class DaemonUnavailable(ConnectionError):
    pass


def socket_path(configured: str = "") -> Path:
    """The configured path; else $RUNTIME_DIRECTORY/control.sock; else /run/madrc-offboard/."""
    if configured:
        return Path(configured)
    runtime = os.environ.get("RUNTIME_DIRECTORY")
    if runtime:
        return Path(runtime.split(":")[0]) / SOCKET_NAME
    return DEFAULT_DIRECTORY / SOCKET_NAME


def request(path: Path, message: dict, timeout_s: float) -> dict:
    """Send one request, read its one-line answer (the CLI side)."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
            client.settimeout(timeout_s)
            client.connect(str(path))
            client.sendall((json.dumps(message) + "\n").encode())
            data = b""
            while not data.endswith(b"\n"):
                chunk = client.recv(65536)
                if not chunk:
                    break
                data += chunk
    except FileNotFoundError:
        raise DaemonUnavailable(f"the daemon is not running (no socket at {path})") from None
    except ConnectionRefusedError:
        raise DaemonUnavailable(f"the daemon is not running (nobody listens on {path})") from None
    except PermissionError:
        raise DaemonUnavailable(f"no permission to use {path} (group of the service?)") from None
    except TimeoutError:
        raise DaemonUnavailable(f"the daemon did not answer within {timeout_s:g} s") from None
    except OSError as error:
        raise DaemonUnavailable(f"cannot talk to the daemon at {path}: {error.strerror}") from None
    try:
        return json.loads(data)
    except ValueError:
        raise DaemonUnavailable("the daemon's answer was not JSON") from None
