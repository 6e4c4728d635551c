"""The robust-design search of the DMPFC tuning (``hil tune``): one job per module.

- :mod:`~hil.tune.space`: the space file (schema "tune/1"), its candidates (grid or Latin hypercube) and
  the nominal requirement.
- :mod:`~hil.tune.search`: every candidate designed once and flown on the campaign's same draws with the
  campaign package's own offline tasks on Dask, plus its nominal case; rows kept for resume.
- :mod:`~hil.tune.front`: each candidate's probabilities (the campaign report's own), the Pareto front of
  (nominal settling, P(all) lower bound), the choice.
- :mod:`~hil.tune.report`: the candidates table, summary, figure and the chosen tuning's TOML.
- :mod:`~hil.tune.runner`: a whole search; :mod:`~hil.tune.cli`: the ``hil tune`` command.

Imports run one way: space, front, search, report, runner, cli. Of the rest of hil it uses hil.campaign
(file, tasks, cluster, store, rows, report, errors) and hil.metrics.

Allowed imports: flightsw.base, flightsw.configs, flightsw.control, hil.
"""
