"""console: the viser page where a user clicks start and goal and compares the planners.

A client of the planning server like any other: it speaks only through ``server``'s client and
messages, never importing ``models``.
"""
