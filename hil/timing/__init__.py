"""``hil timing``: timing qualification of the flight software on this machine, judged against its own floor.

The package owns the suite end to end, one job per module:

* `commands`: the command lines of what it measures (the wall-clock flight
  software, the bare-loop floor, cyclictest, ``hil run``) and the CPU and
  SCHED_FIFO priorities they run at;
* `stress`: the stress phase's load (stress-ng through `hil.load`, else its own hogs);
* `processes`: starting, waiting for and stopping those processes;
* `measure`: the windows (quiet, then under load), all measurements side by side;
* `figures`: each window's figures and per-cycle arrays, cut from the files written;
* `criteria`: the rules, pure functions of the figures and the floor;
* `suite`: measure, judge, report: the verdict and the exit status;
* `report` and `plots`: junit.xml, timing.json, summary.md and the PNG plots;
* `cli`: the ``hil timing`` options and entry point (its docstring is the command's help).

Allowed imports: flightsw, hil.load, hil.netns.
"""
