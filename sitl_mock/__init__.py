"""sitl_mock: a simulated ArduCopter autopilot speaking MAVLink, for laptops and CI.

Layers: ``physics`` (pure airframe), ``control`` (pure inner loops), ``vehicle`` (modes,
arming, targets, failsafe; injected time), ``params`` (table and persistence), ``endpoint``
(MAVLink semantics per link), ``server`` (sockets and the event loop), ``cli``.
Importing the package does nothing else.
"""
