"""The base layer: what every other layer of the flight software may use.

Config-field specs and TOML loading (:mod:`~flightsw.base.schema`), the error
family (:mod:`~flightsw.base.errors`) and named events with their severities
(:mod:`~flightsw.base.events`), and the interface contract's numbers that
several layers share (:mod:`~flightsw.base.icd`).

Allowed imports: none from flightsw.
"""
