"""swarm-service: online-learned altitude control for drone swarms.

Importing this package does nothing: no I/O, no environment changes.
"""

__version__ = "0.1.0"
