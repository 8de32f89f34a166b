"""Control-socket authorisation (issue 10): the daemon reads each peer's credentials
from the kernel (SO_PEERCRED, SO_PEERGROUPS). Status is open to any local user;
commands that move or stop a vehicle need root, the daemon's uid or the control group.
The real daemon, its real socket, the real CLI run as other users (the tests run as
root), an emulator as the vehicle."""

from __future__ import annotations

import grp
import json
import os
import pwd
import shutil
import socket
import stat
import tempfile
import time
from pathlib import Path

import pytest
from services import Daemon

from madrc_offboard.control_socket import (
    OVERFLOW_ID,
    READ_ONLY,
    ControlPolicy,
    Peer,
    control_policy,
)
from madrc_offboard.errors import ConfigError
from madrc_offboard.fleet import COMMANDS
from madrc_offboard.service import UNPRIVILEGED_CONNECTIONS, UNPRIVILEGED_EVERY_S

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="runs the CLI as other users")


def _control_group() -> grp.struct_group:
    """A group of this machine that nobody is not in: the daemon's control group."""
    nobody = pwd.getpwnam("nobody")
    return next(
        g
        for g in sorted(grp.getgrall(), key=lambda g: g.gr_gid)
        if 0 < g.gr_gid < OVERFLOW_ID and g.gr_gid != nobody.pw_gid and not g.gr_mem
    )


@pytest.fixture
def reachable_socket():
    """A socket path that every user can reach (pytest's tmp_path is root's alone)."""
    directory = Path(tempfile.mkdtemp(prefix="madrc-auth-"))
    directory.chmod(0o755)
    yield directory / "control.sock"
    shutil.rmtree(directory, ignore_errors=True)


def _commands(daemon: Daemon) -> list[dict]:
    return [e for e in daemon.events() if e.get("event") == "control_command"]


def test_a_non_member_may_read_status_but_not_move_the_vehicle(
    tmp_path, vehicles, reachable_socket
):
    group = _control_group()
    alpha = vehicles("alpha")
    daemon = Daemon(
        tmp_path,
        {"alpha": alpha.port},
        service=f'control_group: "{group.gr_name}"',
        socket=reachable_socket,
    ).start()
    outsider = ("nobody", "nogroup", [])
    member = ("nobody", "nogroup", [group.gr_gid])  # by a supplementary group
    by_primary = ("nobody", group.gr_name, [])  # by its primary group
    asked: list[tuple[str, int, bool]] = []  # (command, pid, allowed)
    try:
        assert stat.S_IMODE(os.stat(reachable_socket).st_mode) == 0o666
        daemon.wait(lambda: daemon.vehicle("alpha")["link"] == "up", 20, "link")

        refused, pid = daemon.cli_as(*outsider, "takeoff", "--alt", "1.0")
        assert refused.returncode == 3, refused.stderr
        assert refused.stderr.count("\n") == 1  # one line: the reason, naming the uid
        assert f"refused for uid {OVERFLOW_ID} (pid {pid})" in refused.stderr
        assert f"group {group.gr_name} (gid {group.gr_gid})" in refused.stderr
        asked.append(("takeoff", pid, False))
        assert daemon.vehicle("alpha")["phase"] == "idle"

        took_off, pid = daemon.cli_as(*member, "takeoff", "--alt", "1.0")
        assert took_off.returncode == 0, took_off.stderr
        asked.append(("takeoff", pid, True))
        daemon.wait(
            lambda: abs((daemon.vehicle("alpha")["position_ned_m"] or [0, 0, 0])[2] + 1.0) < 0.1,
            60,
            "hover at 1 m",
        )

        for command in (["land"], ["kill"], ["mission", "stop"]):
            refused, pid = daemon.cli_as(*outsider, *command)
            assert refused.returncode == 3, refused.stderr
            assert f"refused for uid {OVERFLOW_ID} (pid {pid})" in refused.stderr
            asked.append((command[0] if command[0] != "mission" else "mission_stop", pid, False))
        status, pid = daemon.cli_as(*outsider, "status")
        assert status.returncode == 0, status.stderr
        assert "alpha: flying" in status.stdout
        assert daemon.vehicle("alpha")["phase"] == "flying"  # nothing moved it

        landed, pid = daemon.cli_as(*by_primary, "land")
        assert landed.returncode == 0, landed.stderr
        assert "alpha" in landed.stdout
        asked.append(("land", pid, True))
        daemon.wait_phase("alpha", "idle", 60)
        assert daemon.vehicle("alpha")["ending"] == "LANDED"
    finally:
        assert daemon.stop() == 0
    logged = {(e["command"], e["pid"], e["allowed"]): e for e in _commands(daemon)}
    for command, pid, allowed in asked:
        event = logged[(command, pid, allowed)]  # each command: who asked, what came of it
        assert event["uid"] == OVERFLOW_ID and event["vehicle"] is None
        primary = group.gr_gid if (command, allowed) == ("land", True) else OVERFLOW_ID
        assert event["gid"] == primary
        assert event["level"] == ("info" if allowed else "warning")


def _as_nobody_holding_connections(path: Path, report, proceed) -> None:
    """In a forked child: drop to nobody, open 40 connections, ask status on each, ask
    10 at once on one that answered; report what came back, hold them all until told."""
    os.setgroups([])
    os.setgid(OVERFLOW_ID)
    os.setuid(OVERFLOW_ID)
    held, answered = [], []
    for _ in range(40):
        client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        client.settimeout(10.0)
        client.connect(str(path))
        held.append(client)
    for client in held:
        try:
            client.sendall(b'{"command": "status"}\n')
            reply = client.makefile("rb").readline()
            if reply.startswith(b'{"ok": true'):
                answered.append(client)
            else:  # one too many: told so, in one line
                assert b"connections from outside the control group" in reply, reply
        except OSError:  # closed by the daemon before our request was read
            pass
    started = time.monotonic()
    answered[0].sendall(b'{"command": "status"}\n' * 10)
    replies = answered[0].makefile("rb")
    assert all(replies.readline().startswith(b'{"ok": true') for _ in range(10))
    report.write(json.dumps({"answered": len(answered), "ten_s": time.monotonic() - started}))
    report.close()
    proceed.read()


def test_outsiders_cannot_crowd_out_the_operators(tmp_path, vehicles, reachable_socket):
    """A user outside the group may hold only a few connections, and its requests are
    paced; root is not counted among them and gets in meanwhile."""
    alpha = vehicles("alpha")
    daemon = Daemon(tmp_path, {"alpha": alpha.port}, socket=reachable_socket).start()
    try:
        child_out, parent_in = os.pipe()
        parent_out, child_in = os.pipe()
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                os.close(child_out)
                os.close(child_in)
                _as_nobody_holding_connections(
                    reachable_socket, os.fdopen(parent_in, "w"), os.fdopen(parent_out)
                )
            except BaseException:
                code = 1
            os._exit(code)
        os.close(parent_in)
        os.close(parent_out)
        with os.fdopen(child_out) as report, os.fdopen(child_in, "w") as proceed:
            seen = json.loads(report.read() or "{}")
            assert seen.get("answered") == UNPRIVILEGED_CONNECTIONS, seen
            assert seen["ten_s"] >= 9 * UNPRIVILEGED_EVERY_S, seen  # paced
            status = daemon.cli("status")  # while the outsider holds all it may
            assert status.returncode == 0, status.stderr
            landing = daemon.cli("land")
            assert landing.returncode == 3 and "no vehicle is in the air" in landing.stderr
            proceed.write("done")
        _, code = os.waitpid(pid, 0)
        assert os.WEXITSTATUS(code) == 0
    finally:
        assert daemon.stop() == 0
    assert any(e.get("event") == "control_connections_refused" for e in daemon.events())


def test_the_policy():
    policy = ControlPolicy(daemon_uid=990, gid=991, group="madrc-offboard")
    outsider = Peer(pid=7, uid=1000, gid=1000, groups=(100, 27))
    assert policy.refusal("status", outsider) is None
    assert READ_ONLY == {"status"} and READ_ONLY <= set(COMMANDS)  # a new one is a decision
    for command in ("takeoff", "land", "kill", "mission_start", "mission_stop", "reboot", None):
        assert "uid 1000 (pid 7)" in policy.refusal(command, outsider)
    assert policy.refusal(["status"], outsider)  # not a string: not read-only
    assert policy.refusal("land", Peer(7, 0, 0, ())) is None  # root
    assert policy.refusal("land", Peer(7, 990, 990, ())) is None  # the daemon's own uid
    assert policy.refusal("land", Peer(7, 1000, 991, ())) is None  # primary group
    assert policy.refusal("land", Peer(7, 1000, 1000, (100, 991))) is None  # supplementary
    # in a user namespace everyone unmapped reads as the overflow ids: never enough
    nobody = ControlPolicy(daemon_uid=OVERFLOW_ID, gid=991, group="g")
    assert nobody.refusal("land", Peer(7, OVERFLOW_ID, OVERFLOW_ID, (OVERFLOW_ID,)))


def test_the_control_group_is_checked_at_start(tmp_path):
    assert control_policy("").gid == os.getgid()
    assert control_policy(str(_control_group().gr_gid)).group == _control_group().gr_name
    with pytest.raises(ValueError, match="no such group"):
        control_policy("no-such-group-here")
    with pytest.raises(ValueError, match="overflow group"):
        control_policy(str(OVERFLOW_ID))
    from madrc_offboard.config import parse_config
    from madrc_offboard.service import Service

    config = parse_config("service: {control_group: no-such-group-here}\n")
    with pytest.raises(ConfigError, match=r"service\.control_group"):
        Service(config, tmp_path / "control.sock")
