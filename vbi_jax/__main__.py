"""``python -m vbi_jax`` is the ``vbi-jax`` command."""

from .cli import main

raise SystemExit(main())
