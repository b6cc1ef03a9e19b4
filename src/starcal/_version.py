"""The package version (one place; pyproject.toml gives the same for the installer)."""

__version__ = "0.2.0"
