"""console: the viser page where a user clicks start and goal and compares the planners.

A client of the planning server like any other: it speaks only through ``server``'s client and
messages, never importing ``models``.

The page itself is :class:`console.app.NoeConsole` (``noe console``, ``noe demo``); it is not
re-exported here, so that ``noe --help`` does not pay for importing viser and matplotlib.
"""

from .raycast import intersect_heightfield as intersect_heightfield
