"""The devices layer: the gyro and fin servos as typed values, over CAN or MAVLink HIL.

Drivers at the edge: they turn frames into typed samples (and bad frames into
counted rejections) and fin commands back into frames.

Allowed imports: flightsw.base, flightsw.timing.
"""
