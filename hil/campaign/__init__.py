"""Monte Carlo dispersion campaigns (``hil campaign``): one job per module.

- :mod:`~hil.campaign.file`: the campaign file (schema, dispersions, the draw of a case).
- :mod:`~hil.campaign.offline`: the offline tier, many cases per numpy operation (the flight's own
  control step and the simulator's own airframe on arrays of cases); :mod:`~hil.campaign.batch_metrics`
  reduces a batch's step metrics as it flies.
- :mod:`~hil.campaign.sil`: the SIL tier, each case a lockstep ``hil run`` over its own bus.
- :mod:`~hil.campaign.rows`: one result row per case and controller; :mod:`~hil.campaign.store` keeps them on
  disk (Parquet or CSV parts, resume).
- :mod:`~hil.campaign.cluster`: the Dask client, the workers' progress; :mod:`~hil.campaign.tasks`: what a worker
  runs; :mod:`~hil.campaign.stability_map`: the (C_L_alpha, C_L_delta) map.
- :mod:`~hil.campaign.report`: summary, probabilities and figures; :mod:`~hil.campaign.runner`: a whole campaign
  (or one case again); :mod:`~hil.campaign.cli`: the ``hil campaign`` command.

Imports run one way: each module imports public names, at its top, of modules earlier in the order errors,
file, batch_metrics, offline, rows, store, cluster, tasks, sil, stability_map, report, runner, cli. Of the rest of
hil it uses hil.metrics, hil.offline and hil.scenario, and for the SIL tier hil.run_bus and
hil.sim.truth. Dask, pyarrow and scipy are optional extras, imported where they are used.

Allowed imports: flightsw.base, flightsw.configs, flightsw.control, sim, hil.
"""
