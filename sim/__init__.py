"""The physics: models of the airframe and what is bolted to it, with no I/O and no clock.

The nonlinear 2-D airframe (`sim.airframe`, Škrjanc 2006 Eq. 1-8), the fin servos
(`sim.actuator`, G_a of Eq. 11) and the gyro (`sim.gyro`, G_s of Eq. 11) with their exact
discretisation (`sim.integrators`), the transport delay (`sim.delay`, Eq. 12), the parameter
dispersions of the paper's Sec. 4 (`sim.dispersion`), and the plant that steps them together
(`sim.plant`). Time here is the models' own, a step count advanced by the caller; files,
buses and the wall clock are ``hil``'s.

Allowed imports: none from flightsw or hil.
"""
