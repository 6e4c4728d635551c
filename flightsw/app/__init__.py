"""The application layer: the flight config, the topology that wires a cycle, the commands.

The one place that knows every other layer: the flight config assembled from
each layer's sections, the topology, the flight log, ``flightsw run`` and the
command line.

Allowed imports: flightsw.base, flightsw.control, flightsw.timing, flightsw.devices, flightsw.ground, flightsw.configs.
"""
