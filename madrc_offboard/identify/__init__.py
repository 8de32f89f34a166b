"""Bring-up, step 1: identify the vehicle's model from flight (issue 8)."""
