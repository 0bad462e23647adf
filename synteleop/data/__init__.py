"""Data files shipped in the package: the synergy bases and the landmark noise model (JSON)."""

from importlib import resources
from pathlib import Path


def data_path(name: str) -> Path:
    """Path of the packaged data file `name` (e.g. "default_synergies.json"), where the package is installed."""
    return Path(str(resources.files(__name__).joinpath(name)))
