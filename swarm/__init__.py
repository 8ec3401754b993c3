"""ftiss-swarm ground station: bearing-only FTISS formation control (Cheah & Deghat)."""

# The one place the version is written: pyproject.toml reads it ([tool.setuptools.dynamic]), so the
# installed metadata (importlib.metadata.version("ftiss-swarm")) and `swarm --version` agree.
__version__ = "0.1.0"
