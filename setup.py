"""Package discovery only (everything else is in pyproject.toml).

The repository's ``configs/`` directory is shipped as the data package ``swarm.examples``: one copy,
mapped with ``package_dir`` (its subdirectories, paper/, sitl/, ..., are listed as its subpackages so
setuptools does not warn about them; their YAML files are package data, pyproject.toml
``[tool.setuptools.package-data]``). pyproject.toml's ``[tool.setuptools.packages.find]`` cannot add
a package that lives outside the discovered tree, hence this file.
"""
from pathlib import Path

from setuptools import find_namespace_packages, setup

HERE = Path(__file__).resolve().parent
CONFIGS = "configs"

examples = ["swarm.examples"] + sorted(
    "swarm.examples." + ".".join(d.relative_to(HERE / CONFIGS).parts)
    for d in (HERE / CONFIGS).rglob("*") if d.is_dir() and "__pycache__" not in d.parts
)

setup(
    packages=find_namespace_packages(include=["swarm", "swarm.*", "sitl", "sitl.*"],
                                     exclude=["*.__pycache__"]) + examples,
    package_dir={"swarm.examples": CONFIGS},
)
