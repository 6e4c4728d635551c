"""The plant ``hil sim`` flies: the airframe config's, dispersed by a case or by a scenario's draw.

:func:`build_plant` gives the :class:`sim.plant.Plant` of a run: the config's
airframe under a named dispersion case (``--case``), or, when the scenario has a
``[plant]`` table, the plant drawn for it exactly as a campaign case's is, with
the gyro's noise and bias of the options and the command delay T_d of the time mode.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict

import numpy as np

from flightsw.base.errors import ConfigError
from flightsw.control.airframe import AirframeConfig
from hil.sim.options import SimOptions
from sim.plant import Plant

__all__ = ["build_plant"]


def build_plant(cfg: AirframeConfig, options: SimOptions, command_delay_s: float) -> Plant:
    """The plant of a run, its gyro noise seeded from the options.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config (with any overrides already merged).
    options : SimOptions
        Gives the dispersion case or the scenario's ``plant``, the gyro's noise, bias and seed.
    command_delay_s : float
        The plant's delay line T_d, s (0 in real time, where the delay is real).

    Returns
    -------
    Plant
        Ready to step.

    Raises
    ------
    ConfigError
        The simulator refused a parameter.
    """
    raw = copy.deepcopy(dict(cfg.raw))
    gyro = dict(raw["gyro"])
    gyro["noise_std_rad_s"] = options.gyro_noise_std_rad_s
    gyro["bias_rad_s"] = options.gyro_bias_rad_s
    raw["gyro"] = gyro
    plant_options = cfg.simulation.plant_options()
    rng = (np.random.Generator(np.random.PCG64(np.random.SeedSequence(list(options.seed_entropy))))
           if options.seed_entropy else np.random.default_rng(options.seed))
    try:
        if options.plant is not None:
            return _dispersed_plant(cfg, options, command_delay_s, rng)
        return Plant.from_config(
            raw, dispersion_case=options.dispersion_case, command_delay_s=command_delay_s,
            gyro_sample_interval_s=cfg.timing.sample_time_s, rng=rng, **plant_options)
    except ValueError as exc:
        raise ConfigError(f"simulator: {exc}") from None


def _dispersed_plant(cfg: AirframeConfig, options: SimOptions, command_delay_s: float,
                     rng: np.random.Generator) -> Plant:
    """The plant of a scenario's [plant] table, built exactly as a campaign case's.

    The mapping of a draw onto the simulator's parameters is the campaign's own
    (:func:`hil.campaign.offline.case_params`), so that the SIL tier flies the
    plant the offline tier flies.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    options : SimOptions
        Gives ``plant`` (a :class:`hil.scenario.PlantSection`) and the gyro's noise and bias.
    command_delay_s : float
        The plant's T_d.
    rng : numpy.random.Generator
        The gyro's noise stream.

    Returns
    -------
    Plant
        Reset at the drawn initial pitch rate, trimmed at zero rate.
    """
    from hil.campaign.offline import case_params
    draw = dict(asdict(options.plant), gyro_noise_std_rad_s=options.gyro_noise_std_rad_s,
                gyro_bias_rad_s=options.gyro_bias_rad_s, computational_delay_s=command_delay_s)
    airframe, actuator, gyro, _ = case_params(cfg, draw)
    plant = Plant(airframe, actuator, gyro, command_delay_s=command_delay_s,
                  gyro_sample_interval_s=cfg.timing.sample_time_s, rng=rng, **cfg.simulation.plant_options())
    v = airframe.airspeed_m_s
    plant.reset((v, 0.0, 0.0, options.plant.initial_pitch_rate_rad_s), trim_state=(v, 0.0, 0.0, 0.0))
    limit = options.plant.servo_rate_limit_rad_s
    if math.isfinite(limit):
        for servo in plant.actuators.servos:
            servo.set_fault("slow", limit)
    return plant

