"""Bring-up, step 2: tune the controller's gains by batch simulation (issue 8)."""
