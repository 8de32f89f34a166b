"""The vehicle link's reading, over a real UDP socket and the real event loop: a position
read as it came ends a read (its tick is due), and what is queued behind it is read on
the loop's next turn, none of it lost; behind a position that waited (the process was
held), the socket is drained, so that the tick answers the newest."""

import asyncio
import socket
import time

from madrc_offboard.link import DRAINED_WITHIN_S, VehicleLink
from madrc_offboard.mavlink import mavlink, pack

HEARTBEAT = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
TEXT = mavlink.MAVLink_statustext_message(6, b"after the position")


def _position(boot_ms: int):
    return mavlink.MAVLink_local_position_ned_message(boot_ms, 0.0, 0.0, -1.0, 0, 0, 0)


def _read(queued_then) -> tuple[list, list]:
    """The messages one ``_readable`` call hands on, then all of them once the loop has
    turned a few times. ``queued_then(send)`` queues datagrams with ``send(message)``;
    loopback's sendto has each on the link's socket when it returns, and the loop does
    not run meanwhile."""

    async def check() -> tuple[list, list]:
        heard = []
        link = VehicleLink("udpin:127.0.0.1:0", 255, 190, 1, lambda m, _: heard.append(m), 1)
        link.open()
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        address = link.connection.port.getsockname()
        try:
            queued_then(lambda message: sender.sendto(pack(mav, message), address))
            assert heard == []
            link._readable()  # what the loop calls when the socket is readable
            first = [m.get_type() for m in heard]
            for _ in range(5):  # the selector reports the socket again: the rest follows
                await asyncio.sleep(0.01)
            return first, [m.get_type() for m in heard]
        finally:
            sender.close()
            link.close()

    return asyncio.run(check())


def test_a_position_read_as_it_came_ends_the_read_and_the_rest_follows():
    def queue(send) -> None:
        for message in (HEARTBEAT, _position(20), TEXT, HEARTBEAT):
            send(message)

    first, every = _read(queue)
    assert first == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert every == ["HEARTBEAT", "LOCAL_POSITION_NED", "STATUSTEXT", "HEARTBEAT"]


def test_behind_a_position_that_waited_the_socket_is_drained_to_the_newest():
    def queue(send) -> None:
        send(HEARTBEAT)
        send(_position(20))
        time.sleep(2 * DRAINED_WITHIN_S)  # the process held: that position waited
        send(_position(40))
        send(TEXT)

    first, every = _read(queue)
    # on to the newest position, which came just now: the read stops there
    assert first == ["HEARTBEAT", "LOCAL_POSITION_NED", "LOCAL_POSITION_NED"]
    assert every == [*first, "STATUSTEXT"]
