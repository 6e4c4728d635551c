"""The interface contract's numbers that more than one layer needs (icd.md, "CAN bus").

The CAN codec reads the frame layout from the DBC file; these are the ICD's own
values, which the config bounds and the MAVLink parameter bounds use, and which
a test checks the shipped DBC against.
"""

from __future__ import annotations

#: FIN_CMD carries each fin as a signed 12-bit count of this step.
FIN_CMD_QUANTUM_RAD = 1e-4
#: The largest |fin| FIN_CMD can carry: 2047 steps.
FIN_CMD_LIMIT_RAD = 0.2047
#: NODE_STATUS is sent once a second by every node.
NODE_STATUS_RATE_HZ = 1.0
