"""``madrc-offboard keys new|show|install --vehicle NAME``: a vehicle's signing key.

- ``new``: 32 random bytes (``secrets``) as 64 hex characters and a newline, mode 0600
  from the moment the file exists, at the vehicle's ``signing_key`` or, when that is
  empty, at ``$STATE_DIRECTORY/keys/NAME.key`` (else ``./keys/NAME.key``: the state
  directory is where the flight logs go by default, ``$STATE_DIRECTORY/flights``). An
  existing key is kept unless ``--force``.
- ``show``: the file, the key and its fingerprint (SHA-256 of the key, 8 bytes).
- ``install``: SETUP_SIGNING (msg 256: target, the key, our current timestamp) to the
  vehicle over its configured link or ``--connect`` — the key travels in the clear, so
  over a link the user trusts (USB, a cable; ArduPilot accepts it unsigned on its USB
  port, SERIAL0, only, once it has a key) — then waits for a HEARTBEAT signed with the
  key: the vehicle signs now. Without one it says that it could not confirm, and why
  it may be (armed, another key already set, an autopilot without signing). A vehicle
  that holds the previous key (``NAME.key.old``, from ``keys new --force``) is sent a
  SETUP_SIGNING signed with it as well — how a key is changed over a link that already
  signs; once the new key is confirmed the old file is removed.

Exit codes as the CLI's others: 0 done, 2 bad input (an unknown vehicle, a bad key file,
a link that cannot be opened), 3 refused or not confirmed.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .config import Config, VehicleLinkConfig, signing_key_path
from .errors import ConfigError
from .signing import (
    KeyFileError,
    Signing,
    fingerprint,
    previous_path,
    read_key,
    timestamp_now,
    write_new_key,
)

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_REFUSED = 3
INSTALL_LINK_ID = 254  # ours while installing: not a stream the daemon uses (its index)
SETUP_REPEATS = 3  # SETUP_SIGNING is not acknowledged: sent a few times against loss


@dataclass(frozen=True)
class Outcome:
    code: int
    lines: tuple[str, ...]


def default_key_path(name: str) -> Path:
    state = os.environ.get("STATE_DIRECTORY")
    root = Path(state.split(":")[0]) if state else Path(".")
    return root / "keys" / f"{name}.key"


def _vehicle(config: Config, name: str) -> tuple[int, VehicleLinkConfig]:
    for index, vehicle in enumerate(config.vehicles):
        if vehicle.name == name:
            return index, vehicle
    names = ", ".join(v.name for v in config.vehicles)
    raise ConfigError("--vehicle", name, f"no such vehicle in the configuration ({names})")


def key_path(config: Config, name: str) -> tuple[int, Path, bool]:
    """(index, the key file, whether the configuration names it)."""
    index, vehicle = _vehicle(config, name)
    configured = signing_key_path(vehicle)
    return index, configured or default_key_path(name), configured is not None


def new(config: Config, name: str, force: bool) -> Outcome:
    index, path, configured = key_path(config, name)
    try:
        key = write_new_key(path, force)
    except FileExistsError:
        return Outcome(
            EXIT_REFUSED,
            (
                f"keys new: {path} exists; kept (--force replaces it, and the vehicle then "
                "needs the new key: keys install)",
            ),
        )
    except OSError as error:
        raise ConfigError(
            f"vehicles[{index}].signing_key", str(path), f"cannot be written: {error.strerror}"
        ) from None
    lines = [f"keys new: {path} (mode 0600), fingerprint {fingerprint(key)}"]
    if force and previous_path(path).is_file():
        lines.append(
            f"  the key it replaced: {previous_path(path)} (keys install signs the new one "
            "over with it)"
        )
    if not configured:
        lines.append(
            f"  set vehicles[{index}].signing_key: {path.resolve()} in the configuration, "
            "then: keys install"
        )
    return Outcome(EXIT_OK, tuple(lines))


def _read(index: int, path: Path) -> bytes:
    try:
        return read_key(path)
    except KeyFileError as error:
        raise ConfigError(f"vehicles[{index}].signing_key", str(path), error.reason) from None


def show(config: Config, name: str) -> Outcome:
    index, path, _ = key_path(config, name)
    key = _read(index, path)
    lines = [f"file: {path}", f"key: {key.hex()}", f"fingerprint: {fingerprint(key)}"]
    if previous_path(path).is_file():
        lines.append(f"previous key, not installed yet: {previous_path(path)}")
    return Outcome(EXIT_OK, tuple(lines))


def _is_autopilot_heartbeat(message, vehicle: VehicleLinkConfig) -> bool:
    from .link import NOT_AUTOPILOTS
    from .mavlink import mavlink

    return (
        message.get_type() == "HEARTBEAT"
        and message.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        and message.type not in NOT_AUTOPILOTS
        and vehicle.system_id in (0, message.get_srcSystem())
        and vehicle.component_id in (0, message.get_srcComponent())
    )


def install(config: Config, name: str, connect: str | None, timeout_s: float, say=None) -> Outcome:
    """SETUP_SIGNING to the vehicle, then a signed HEARTBEAT from it to confirm."""
    from .mavlink import mavlink, open_connection, pack

    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    index, path, _ = key_path(config, name)
    key = _read(index, path)
    _, vehicle = _vehicle(config, name)
    url = connect or vehicle.connect
    field = "--connect" if connect else f"vehicles[{index}].connect"
    try:
        connection, _ = open_connection(url, config.service.system_id, config.service.component_id)
    except OSError as error:
        raise ConfigError(field, url, f"cannot open: {error}") from None
    say(
        f"keys install: SETUP_SIGNING carries the key in the clear — {url} must be a link you trust"
    )

    def send(message) -> None:
        connection.write(pack(connection.mav, message))

    def gcs_heartbeat() -> None:
        send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )

    def receive(until: float, wanted) -> object | None:
        """The first message that ``wanted`` accepts before ``until``; a GCS HEARTBEAT
        each second meanwhile (a TCP or udpout link learns us from it)."""
        beat = 0.0
        while time.monotonic() < until:
            if time.monotonic() - beat >= 1.0:
                gcs_heartbeat()
                beat = time.monotonic()
            message = connection.recv_match(blocking=True, timeout=0.1)
            if message is None:
                continue
            if message.get_type() == "STATUSTEXT" and vehicle.system_id in (
                0,
                message.get_srcSystem(),
            ):
                texts.append(message.text)
            if wanted(message):
                return message
        return None

    texts: list[str] = []
    try:
        deadline = time.monotonic() + timeout_s
        heard = receive(deadline, lambda m: _is_autopilot_heartbeat(m, vehicle))
        if heard is None:
            return Outcome(
                EXIT_REFUSED, (f"keys install: no vehicle HEARTBEAT on {url} in {timeout_s} s",)
            )
        target = (heard.get_srcSystem(), heard.get_srcComponent())
        if heard.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
            return Outcome(
                EXIT_REFUSED,
                (f"keys install: vehicle {target[0]} is armed; a key is installed on the ground",),
            )
        setup = mavlink.MAVLink_setup_signing_message  # its timestamp: ours, now
        for _ in range(SETUP_REPEATS):  # unsigned: a vehicle without a key takes it
            send(setup(target[0], target[1], list(key), timestamp_now()))
            time.sleep(0.1)
        old = _previous_key(index, path)
        if old is not None:  # signed with the key it holds: a signing vehicle takes it
            Signing(old, "required", INSTALL_LINK_ID).attach(connection.mav)
            for _ in range(SETUP_REPEATS):
                send(setup(target[0], target[1], list(key), timestamp_now()))
                time.sleep(0.1)
        # from now on the vehicle's frames are checked with the key: only a genuine signed
        # HEARTBEAT of it confirms (an unsigned one comes back as BAD_DATA)
        Signing(key, "required", INSTALL_LINK_ID).attach(connection.mav)
        confirmed = receive(
            time.monotonic() + timeout_s,
            lambda m: (
                m.get_type() == "HEARTBEAT"
                and m.get_signed()
                and (m.get_srcSystem(), m.get_srcComponent()) == target
            ),
        )
    finally:
        connection.close()
    told = f" (the vehicle said: {'; '.join(texts[-3:])})" if texts else ""
    if confirmed is None:
        return Outcome(
            EXIT_REFUSED,
            (
                f"keys install: sent SETUP_SIGNING to {target[0]}/{target[1]}, but could not "
                f"confirm: no HEARTBEAT signed with key {fingerprint(key)} within "
                f"{timeout_s} s{told}. It may refuse SETUP_SIGNING on this link (ArduPilot "
                "takes an unsigned one on its USB port only once it has a key), hold "
                "another key, or not sign at all (PX4 before v1.17).",
            ),
        )
    done = [
        f"keys install: vehicle {target[0]}/{target[1]} signs with key "
        f"{fingerprint(key)} (a signed HEARTBEAT confirmed it){told}"
    ]
    if previous_path(path).is_file():
        previous_path(path).unlink()
        done.append(f"  the previous key {previous_path(path)} is no longer needed: removed")
    return Outcome(EXIT_OK, tuple(done))


def _previous_key(index: int, path: Path) -> bytes | None:
    """The key ``keys new --force`` replaced, if it is still there."""
    previous = previous_path(path)
    if not previous.is_file():
        return None
    return _read(index, previous)
