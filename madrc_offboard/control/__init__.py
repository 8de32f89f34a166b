"""The pure controller core: one module per block of the paper, ``core`` composes them.

No sockets, clocks or logging here: state and inputs in, command and state out.
"""
