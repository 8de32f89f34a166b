"""The control socket: a Unix stream socket, mode 0666, one JSON object per line each way.

Requests: ``{"command": "status"}``, ``{"command": "takeoff", "altitude_m": 1.0}``,
``{"command": "mission_start", "mission": {...}}`` (a parsed mission, see
``mission.mission_to_json``), ``{"command": "mission_stop"}``, ``{"command": "land"}``,
``{"command": "kill"}``; any may carry ``"vehicle": NAME`` (default: every vehicle).
Answers: ``{"ok": true, ...}`` or ``{"ok": false, "error": "one line"}``.

Who may ask what (issue 10) is decided by the kernel's word on the peer, not by the
file's mode: the credentials of the process that connected (SO_PEERCRED: pid, uid,
gid, and SO_PEERGROUPS: its supplementary groups), taken by the kernel at connect()
— no /proc look-up that a reused pid could fool, none that the unit's
``ProtectProc=invisible`` would hide. ``status`` is open to any local user who can
open the socket; everything else (take-off, land, kill, missions — any command that
is not read-only, unknown ones included) needs root, the daemon's own uid, or the
control group (``service.control_group``: the daemon's own primary group by default,
under systemd the unit's ``Group=madrc-offboard``) as primary or supplementary group.
The ids are the kernel's, as seen from the daemon's user namespace: a peer outside it
reads as the overflow ids (65534), which never count.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import struct
from dataclasses import dataclass
from pathlib import Path

DEFAULT_DIRECTORY = Path("/run/madrc-offboard")
SOCKET_NAME = "control.sock"
MAX_REQUEST_BYTES = 1 << 20


READ_ONLY = frozenset({"status"})  # what any local user may ask
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)  # Linux ≥ 4.13 (Python 3.11 lacks it)
UCRED = struct.Struct("iII")  # struct ucred: pid_t pid; uid_t uid; gid_t gid
OVERFLOW_ID = 65534  # what an id from outside our user namespace reads as


class DaemonUnavailable(ConnectionError):
    pass


@dataclass(frozen=True)
class Peer:
    """The process at the other end, as the kernel recorded it when it connected."""

    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...]  # supplementary groups


@dataclass(frozen=True)
class ControlPolicy:
    """Who may command the vehicles: root, ``daemon_uid``, or group ``gid``."""

    daemon_uid: int
    gid: int
    group: str  # its name, for the refusal (the number when it has none)

    def refusal(self, command: object, peer: Peer) -> str | None:
        """None when ``peer`` may ask ``command``, else the one-line reason (its uid)."""
        if isinstance(command, str) and command in READ_ONLY:
            return None
        if peer.uid == 0 or (peer.uid == self.daemon_uid and peer.uid != OVERFLOW_ID):
            return None
        if self.gid != OVERFLOW_ID and (peer.gid == self.gid or self.gid in peer.groups):
            return None
        return (
            f"refused for uid {peer.uid} (pid {peer.pid}): commands that move or stop a "
            f"vehicle need root, the service's uid {self.daemon_uid} or group {self.group} "
            f"(gid {self.gid}); status is open to any local user"
        )

    def may_command(self, peer: Peer) -> bool:
        return self.refusal("land", peer) is None


def peer_of(connection: socket.socket) -> Peer:
    """The connected peer's credentials (OSError if the kernel gives none)."""
    pid, uid, gid = UCRED.unpack(
        connection.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, UCRED.size)
    )
    return Peer(pid, uid, gid, _peer_groups(connection, uid, gid))


def _peer_groups(connection: socket.socket, uid: int, gid: int) -> tuple[int, ...]:
    for count in (64, 65536):  # NGROUPS_MAX is 65536; ERANGE: the buffer was too small
        try:
            raw = connection.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * count)
        except OSError as error:
            if error.errno == errno.ERANGE:
                continue
            if error.errno in (errno.ENOPROTOOPT, errno.EINVAL):
                return _database_groups(uid, gid)  # a kernel before 4.13
            raise
        return struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4])
    return ()


def _database_groups(uid: int, gid: int) -> tuple[int, ...]:
    """The group database's word, for kernels without SO_PEERGROUPS: the groups that
    list the peer's user name (what its login would have been given)."""
    import grp
    import pwd

    try:
        name = pwd.getpwuid(uid).pw_name
    except KeyError:
        return ()
    return tuple(g.gr_gid for g in grp.getgrall() if name in g.gr_mem)


def control_policy(configured: str) -> ControlPolicy:
    """``service.control_group`` resolved once, at start-up: a group name or number;
    empty: the daemon's own primary group. ValueError (the reason) for a group that
    does not exist, or the overflow group, which stands for every unmapped peer."""
    import grp

    if not configured:
        gid = os.getgid()
    elif configured.isdigit():
        gid = int(configured)
    else:
        try:
            gid = grp.getgrnam(configured).gr_gid
        except KeyError:
            raise ValueError("no such group") from None
    if gid == OVERFLOW_ID:
        raise ValueError(
            f"gid {gid} is the overflow group: every user outside the daemon's user "
            "namespace reads as it"
        )
    try:
        name = grp.getgrgid(gid).gr_name
    except KeyError:
        name = str(gid)
    return ControlPolicy(os.getuid(), gid, name)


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
