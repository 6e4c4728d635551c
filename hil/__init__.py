"""The hardware-in-the-loop side: everything that makes ``sim`` look like hardware and flies ``flightsw`` against it.

It owns:

- the simulator node (``hil sim``: `hil.sim_node` with its bus links `hil.sim_link` and
  `hil.sim_mavlink`): the gyro and the fin servos on a bus, in lockstep (simulated time) or
  on the wall clock;
- runs (``hil run``: `hil.orchestrator`, `hil.scenario`, `hil.scoring`, `hil.run_plots`,
  `hil.ground_relay`, `hil.load`, `hil.netns`): both processes started on one bus,
  recorded, scored and plotted;
- faults (``hil inject``, ``hil faults``: `hil.inject`, `hil.faults`): faulty nodes on the bus
  and the fault scenarios;
- the offline study and campaigns (``hil study``, ``hil campaign``: `hil.offline`,
  `hil.metrics`, `hil.study`, `hil.linear_analysis`, `hil.campaign` and its modules);
- timing qualification (``hil timing``: `hil.timing_suite`, `hil.timing_criteria`,
  `hil.timing_report`), judged against the machine's own floor.

The command line is `hil.cli` (``python -m hil``).

Allowed imports: flightsw, sim.
"""
