"""Subcommands of the `swarm` CLI, one module each (discovered by `swarm.cli`)."""
