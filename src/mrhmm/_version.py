"""The package's version: one place, read by the package, its metadata (pyproject.toml) and the evaluation's records."""

__version__ = "0.1.0"
