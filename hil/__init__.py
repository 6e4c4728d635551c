"""The hardware-in-the-loop side: everything that makes ``sim`` look like hardware and flies ``flightsw`` against it.

It owns:

- the simulator node (``hil sim``: the package `hil.sim`): the gyro and the fin servos on a
  bus (CAN or MAVLink HIL), in lockstep (simulated time) or on the wall clock;
- runs (``hil run``: `hil.orchestrator` with `hil.run_bus`, `hil.run_commands` and
  `hil.run_processes`; `hil.scenario`, `hil.acceptance`, `hil.scoring`, `hil.run_plots`,
  `hil.ground_relay`, `hil.load`, `hil.netns`): both processes started on one bus,
  recorded, scored and plotted;
- faults (``hil inject``, ``hil faults``: `hil.inject`, `hil.faults`): faulty nodes on the bus
  and the fault scenarios;
- the offline study and campaigns (``hil study``, ``hil campaign``: `hil.offline`,
  `hil.metrics`, `hil.study`, `hil.linear_analysis`, `hil.campaign` and its modules);
- timing qualification (``hil timing``: the package `hil.timing`), judged against the
  machine's own floor.

The command line is `hil.cli` (``python -m hil``).

Allowed imports: flightsw, sim.
"""
