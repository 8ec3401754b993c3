"""The example scenarios, deployments and sweeps, shipped inside the package as ``swarm.examples``.

This directory is the one copy: setup.py maps it to the package ``swarm.examples`` (editable
installs and wheels alike), the commands read it through :mod:`importlib.resources`
(:mod:`swarm.bundled`), and ``swarm examples DIR`` writes it out for a user to edit.
"""
