"""The timing layer's events (ids 200-299): task exceptions, trigger faults, cycle slips.

A condition of the executive or its clock can repeat every cycle; each event's
throttle says how often it is told, and every occurrence is counted
(``flightsw.base.events``). These go to the onboard log only (``ground=False``):
the ground station reads the same counts in SYS_STATUS and the run's summary.
"""

from __future__ import annotations

from flightsw.base.events import Catalogue, Event, Severity

#: A task raised: told once per (group, task, exception type), all counted in ``errors_by_kind``.
TASK_ERROR = Event(200, "TASK_ERROR", Severity.ERROR,
                   "rate group {group!r}: task {task} raised {kind} (logged once per kind, counted after): {error}",
                   throttle_s=None, ground=False)
#: The trigger clock's wait raised (a driver fault): told once per exception type.
TRIGGER_ERROR = Event(201, "TRIGGER_ERROR", Severity.ERROR,
                      "wait_for_trigger raised {kind} (logged once per kind): {error}",
                      throttle_s=None, ground=False)
#: A group ran late or a due run was skipped: at most one told a second per group, every one counted.
CYCLE_SLIP = Event(202, "CYCLE_SLIP", Severity.WARNING,
                   "rate group {group!r}: cycle slip ({slips} so far)", throttle_s=1.0, ground=False)

#: The timing layer's catalogue.
CATALOGUE = Catalogue("timing", 200, (TASK_ERROR, TRIGGER_ERROR, CYCLE_SLIP))
