"""Packaged mission files (``unit-ramp.yaml`` is the demo's)."""
