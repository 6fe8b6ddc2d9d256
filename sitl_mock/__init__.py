"""sitl_mock: a simulated ArduCopter autopilot speaking MAVLink, for laptops and CI.

Layers: ``physics`` (pure airframe), ``control`` (pure horizontal loops), ``vertical`` and
``shaping`` (pure: ArduCopter's vertical controller, throttle path, kinematic shaping),
``vehicle`` (modes, arming, targets, failsafe; injected time), ``params`` (table, aliases and
persistence), ``endpoint`` (MAVLink semantics per link), ``server`` (sockets and the event
loop), ``cli``; ``fit`` replays the real SITL traces (``python -m sitl_mock.fit``).
Importing the package does nothing else.
"""
