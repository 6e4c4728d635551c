"""The application layer: the flight config, the topology that wires a cycle, the commands.

The one place that knows every other layer: the flight config assembled from
each layer's sections, the topology, the health group's monitor, the flight
log, ``flightsw run``, ``flightsw preflight`` and the command line, and the
layer's declared events (``events``, ids 400-499).

Allowed imports: flightsw.base, flightsw.control, flightsw.timing, flightsw.devices, flightsw.ground, flightsw.configs.
"""
