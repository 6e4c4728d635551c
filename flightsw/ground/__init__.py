"""The ground layer: the MAVLink link to a ground station.

Transports (UDP, serial), framing, signing, the vehicle's telemetry and
commands, the parameter table, the separate ground-link process and the wire
to it, and the table of where the link runs (placement).

Allowed imports: flightsw.base, flightsw.control.
"""
