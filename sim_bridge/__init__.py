"""sim_bridge: the delayed-quadrotor plant and (later) its MAVLink emulator.

``sim_bridge.plant`` is pure — no sockets, clocks or logging — and is shared by
the emulator and by ``madrc-offboard study``.
"""
