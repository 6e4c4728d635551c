"""The control layer's events (ids 100-199): mode changes, controller updates, the actuator monitor's reports.

Each is declared once here, with the text the log and the ground station show
(``flightsw.base.events``); the pitch loop and the actuator monitor tell them
through the flight process's one `EventReporter`.
"""

from __future__ import annotations

from flightsw.base.events import Catalogue, Event, Severity

# -- the mode machine (flightsw.control.modes): one event per transition
BOOT_COMPLETE = Event(100, "BOOT_COMPLETE", Severity.INFO, "boot complete: standby, fins neutral")
ACTIVE = Event(101, "ACTIVE", Severity.INFO, "active: armed, {good_run} good gyro samples")
ACTIVE_AGAIN = Event(102, "ACTIVE_AGAIN", Severity.INFO, "active again: {good_run} good gyro samples")
DISARMED = Event(103, "DISARMED", Severity.INFO, "standby: disarmed")
FAILSAFE_SENSOR_FAULT = Event(104, "FAILSAFE_SENSOR_FAULT", Severity.CRITICAL,
                              "FAILSAFE: gyro reports a sensor fault, fins neutral")
FAILSAFE_STREAM_INVALID = Event(105, "FAILSAFE_STREAM_INVALID", Severity.CRITICAL,
                                "FAILSAFE: gyro stream INVALID (bad frames), fins neutral")
FAILSAFE_NO_SAMPLE = Event(106, "FAILSAFE_NO_SAMPLE", Severity.CRITICAL,
                           "FAILSAFE: no good gyro sample for {missed_run} cycles, fins neutral")

# -- the pitch loop
CONTROLLER_UPDATED = Event(110, "CONTROLLER_UPDATED", Severity.INFO, "controller updated: {law}")

# -- the actuator monitor (flightsw.control.actuator_monitor): FIN_POS against the servo model
FIN_NOT_FOLLOWING = Event(120, "FIN_NOT_FOLLOWING", Severity.CRITICAL,
                          "fin {fin} not following its commands: {residual_rad:.4f} rad off the "
                          "servo model for {cycles} cycles; flying on")
FIN_FOLLOWING_AGAIN = Event(121, "FIN_FOLLOWING_AGAIN", Severity.INFO, "fin {fin} following its commands again")
SERVO_FIN_POS_LOST = Event(122, "SERVO_FIN_POS_LOST", Severity.WARNING,
                           "fin servos: no FIN_POS for {cycles} cycles (fin positions unknown)")
SERVO_FIN_POS_BACK = Event(123, "SERVO_FIN_POS_BACK", Severity.INFO, "fin servos: FIN_POS back")

#: The control layer's catalogue.
CATALOGUE = Catalogue("control", 100, (
    BOOT_COMPLETE, ACTIVE, ACTIVE_AGAIN, DISARMED, FAILSAFE_SENSOR_FAULT, FAILSAFE_STREAM_INVALID,
    FAILSAFE_NO_SAMPLE, CONTROLLER_UPDATED, FIN_NOT_FOLLOWING, FIN_FOLLOWING_AGAIN, SERVO_FIN_POS_LOST,
    SERVO_FIN_POS_BACK))
