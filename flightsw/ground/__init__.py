"""The ground layer: the MAVLink link to a ground station.

Transports (UDP, serial), framing, signing; the link (`link`) and its parts,
one job each: telemetry, the parameter service and table, commands and the
vehicle's identity, missions and FTP (not served), STATUSTEXT, flood detection,
log download; the ground layer's events (`events`); what the link sees of the
vehicle and asks of it (`vehicle`: the state declared once, and the
`FlightAccess` Protocol the app's `VehicleAccess` fills); the separate
ground-link process, the flight side's port to it and the wire between them;
and the table of where the link runs (placement).

Allowed imports: flightsw.base, flightsw.control.
"""
