"""The flight software: DMPFC pitch control at 100 Hz (see README.md).

numpy's BLAS gets one thread, before anything imports numpy: the designs are
2x2 and 3x3, and a BLAS worker thread spins while it waits. Such a thread,
created after the executive took SCHED_FIFO and a CPU, inherits both and
starves the very thread it is waiting for (seen in tools/bench_ground_link.py
--cpu 1: the start-up design never finished). A value set in the
environment wins.
"""

import os as _os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")
del _name, _os
