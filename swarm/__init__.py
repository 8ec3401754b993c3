"""ftiss-swarm ground station: bearing-only FTISS formation control (Cheah & Deghat)."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("ftiss-swarm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"
