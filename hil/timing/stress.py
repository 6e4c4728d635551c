"""The stress phase's load: stress-ng (through `hil.load`) where installed, else the suite's own hogs.

Two busy loops and one memory writer, as the issue and ``hil run``'s
[faults.load] run stress-ng; without stress-ng, Python processes doing the
same at normal priority, so that the stress window is never a quiet one.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

__all__ = ["STRESS_CPU_WORKERS", "STRESS_VM_WORKERS", "STRESS_VM_MIB", "StressLoad"]

#: stress-ng as the issue and hil.load run it: 2 busy loops and one memory writer.
STRESS_CPU_WORKERS, STRESS_VM_WORKERS, STRESS_VM_MIB = 2, 1, 128

_HOG_CPU = "while True: pass"
_HOG_MEM = ("b = bytearray({mib} << 20)\n"
            "while True:\n"
            "    for i in range(0, len(b), 4096): b[i] = (b[i] + 1) & 255\n")


class StressLoad:
    """stress-ng where installed, else CPU and memory hog processes at normal priority.

    Parameters
    ----------
    duration_s : float
        Upper bound of its life (stress-ng's --timeout); `stop` ends it earlier.
    """

    def __init__(self, duration_s: float) -> None:
        from hil.load import LoadGenerator, LoadSection

        self.generator = None
        self.hogs: list[subprocess.Popen] = []
        if shutil.which("stress-ng"):
            section = LoadSection(start_s=0.0, duration_s=duration_s, cpu_workers=STRESS_CPU_WORKERS,
                                  vm_workers=STRESS_VM_WORKERS, vm_bytes_mib=STRESS_VM_MIB)
            self.generator = LoadGenerator(section)
            self.kind = " ".join(self.generator.command)
        else:
            self.kind = (f"own hogs: {STRESS_CPU_WORKERS} CPU loops, {STRESS_VM_WORKERS} writer of "
                         f"{STRESS_VM_MIB} MiB (stress-ng not installed)")

    def start(self) -> None:
        """Start the load."""
        if self.generator is not None:
            self.generator.poll(0.0)
            return
        codes = [_HOG_CPU] * STRESS_CPU_WORKERS + [_HOG_MEM.format(mib=STRESS_VM_MIB)] * STRESS_VM_WORKERS
        self.hogs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL) for code in codes]

    def stop(self) -> None:
        """End the load."""
        if self.generator is not None:
            self.generator.stop()
        for hog in self.hogs:
            hog.kill()
            hog.wait()
        self.hogs = []
