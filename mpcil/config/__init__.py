"""The config side of the app: the schema check of ``_target_`` nodes, the value-range rules, the
preflight of a command line before Hydra launches, the build of one row's objects from a composed
config, and the generated key reference of docs/config.md. Plain functions over composed configs:
no Hydra globals.

May import: every library layer below the app (:mod:`mpcil.algos`, :mod:`mpcil.policies`,
:mod:`mpcil.mpc`, :mod:`mpcil.plants`, :mod:`mpcil.demos`, :mod:`mpcil.metrics`,
:mod:`mpcil.tracking`, :mod:`mpcil.core`).
"""
