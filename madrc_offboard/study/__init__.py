"""``madrc-offboard study``: the paper's Section 4 flown on the pure core and plant."""
