"""vbi_app: the applications on top of the two libraries (:mod:`vbi_jax`, :mod:`tuning`).

The ``vbi-jax`` command (:mod:`vbi_app.cli`), scenario files (:mod:`vbi_app.config`), track names
(:mod:`vbi_app.tracks`), figures (:mod:`vbi_app.plots`), the benchmark (:mod:`vbi_app.bench`) and the
studies ``vbi-jax reproduce`` runs (:mod:`vbi_app.studies`).  Nothing in the libraries imports it.
"""
