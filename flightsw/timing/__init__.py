"""The timing layer: the executive that owns time, its clocks and statistics.

The rate-group executive (F Prime's RateGroupDriver/ActiveRateGroup in one),
the wall and trigger clocks it runs on (both implement
:class:`~flightsw.timing.clocks.Clock`; :data:`~flightsw.timing.clocks.CLOCK_SOURCES`
has them by name), cycle-time statistics, real-time settings (SCHED_FIFO, CPU
affinity, memory locking) and the bare sleep-loop floor the executive is
judged against; the layer's declared events (``events``, ids 200-299: task
exceptions, trigger faults, cycle slips).

Allowed imports: flightsw.base.
"""
