"""``python -m vbi_app`` is the ``vbi-jax`` command."""

from .cli import main

raise SystemExit(main())
