"""MAVLink adapter: endpoints, typed telemetry, setpoint builders, commands, signing, and one
autopilot profile per flight stack (``profiles/``: ArduCopter GUIDED, PX4 OFFBOARD).

Only this package knows MAVLink (NED signs, mm and cm/s, type_mask bits, pymavlink message
objects).  Importing the package does nothing: the pure modules (``endpoints``, ``setpoints``,
``errors``, ``limits``) never import pymavlink, and the modules that do (``telemetry``,
``commands``, ``framing``, ``connection``, ``commander``, ``link``, ``signing``) import the
ArduPilot dialect explicitly, never through ``mavutil`` (which sets
``MAVLINK_DIALECT``/``MAVLINK20`` in ``os.environ`` and swaps a process-wide dialect).

``link.VehicleLink`` is the facade the agent uses; behind it: ``connection`` (transport,
signing, frames), ``cache`` (newest telemetry and ages), ``receiver`` (reading, bounded
waits), ``commander`` (COMMAND_ACK), ``streams`` (rates, parameters), ``sender`` (setpoints,
our HEARTBEAT) and the flight stack's ``profiles`` entry.
"""
