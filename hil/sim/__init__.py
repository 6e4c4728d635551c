"""``hil.sim``: the simulator node, ``hil sim``: the ICD's gyro and fin servos played by the ``sim`` models.

It owns the simulated devices' side of each transport (:mod:`~hil.sim.link`,
CAN frames in :mod:`~hil.sim.can_frames`, HIL MAVLink in
:mod:`~hil.sim.mavlink_frames`, the choice in :mod:`~hil.sim.transports`), the
plant a run flies (:mod:`~hil.sim.flown_plant`), the faults the devices suffer
(:mod:`~hil.sim.faults`), the node and its two time modes (:mod:`~hil.sim.node`,
:mod:`~hil.sim.loops`), the truth trace and counters (:mod:`~hil.sim.truth`),
its options (:mod:`~hil.sim.options`) and its command line (:mod:`~hil.sim.cli`).

Allowed imports: flightsw, sim, hil.scenario, hil.campaign.offline.
"""
