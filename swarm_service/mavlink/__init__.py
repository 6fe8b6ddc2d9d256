"""MAVLink adapter: endpoints, typed telemetry, setpoint builders, commands, signing.

Only this package knows MAVLink (NED signs, mm and cm/s, type_mask bits, pymavlink message
objects).  Importing the package does nothing: the pure modules (``endpoints``, ``setpoints``,
``errors``) never import pymavlink, and the modules that do (``telemetry``, ``commands``,
``framing``, ``link``, ``signing``) import the ArduPilot dialect explicitly, never through
``mavutil`` (which sets ``MAVLINK_DIALECT``/``MAVLINK20`` in ``os.environ`` and swaps a
process-wide dialect).
"""
