"""The package version (one place: the distribution's metadata reads it from ``pyproject.toml``)."""

__version__ = "0.1.0"
