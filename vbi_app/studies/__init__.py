"""The studies ``vbi-jax reproduce`` runs, one module each: :mod:`~vbi_app.studies.paper` (the paper's
figures and tables), :mod:`~vbi_app.studies.tuning_cases` (the paper's gains against tuned gains, with
:mod:`~vbi_app.studies.tuning_report`), :mod:`~vbi_app.studies.rough_track` and
:mod:`~vbi_app.studies.train`.  Each has ``write(out, quick=False) -> paths``."""
