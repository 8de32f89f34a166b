"""Packaged configuration files (installed as ``madrc_offboard.configs``)."""
