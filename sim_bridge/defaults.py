"""The emulator's few constants that its command line needs before anything is loaded:
kept here, free of numpy and pymavlink, so that building `madrc-offboard`'s parser — for
every command, `kill` included — does not import the emulator."""

FLAVOURS = ("px4", "ardupilot")
DEFAULT_CONNECT = "udpout:127.0.0.1:14540"  # PX4 SITL's offboard port
