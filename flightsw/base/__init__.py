"""The base layer: what every other layer of the flight software may use.

Config-field specs and TOML loading (:mod:`~flightsw.base.schema`), the error
family (:mod:`~flightsw.base.errors`) and named events with their severities
(:mod:`~flightsw.base.events`). Nothing here knows the pitch axis.

Allowed imports: none from flightsw.
"""
