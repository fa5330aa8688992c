"""server: the planning server (zenoh and standard-library HTTP), its wire schema and a client.

Built on ``models`` and ``terrains``; ``console`` and any other program talk to it over the wire.
"""
