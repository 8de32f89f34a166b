"""madrc-offboard: a ground-station MAVLink flight controller for quadrotors.

The controller is the modified active disturbance rejection controller (MADRC) of
the seed paper (shared/seed/madrc-quadrotor-paper.txt): a time-optimal tracking
differentiator, an extended state observer with a predictor for the attitude
loop's input delay, and a cascaded nonlinear PD.

``madrc_offboard.control`` is the pure core (no sockets, clocks or logging);
everything else is a thin shell around it.
"""

__version__ = "0.1.0"
