"""The control layer: the paper's airframe, its design and the pure control step.

The airframe config (the parameters of paper Eq. 1-11), the linear design
model (Eq. 9-12, 26), the DMPFC design and step (Eq. 13-28) and the reference
compensator (Eq. 29-30), the control law as a pure step, the mixer, the mode
machine and the control group's task
(:class:`~flightsw.control.pitch_loop.PitchLoop`), and the layer's declared
events (``events``, ids 100-199). No I/O and no clock.

Allowed imports: flightsw.base, flightsw.configs.
"""
