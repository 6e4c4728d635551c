"""The ground layer: the MAVLink link to a ground station.

Transports (UDP, serial), framing, signing, the vehicle's telemetry and
commands, the parameter table, and the separate ground-link process.

Allowed imports: flightsw.base, flightsw.control.
"""
