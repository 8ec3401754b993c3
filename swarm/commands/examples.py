"""`swarm examples DIR [--force]`, `swarm examples --list`: write the packaged example configs (the
paper's scenarios, the SITL and hardware deployments, the sweeps, the replay scenario) and the SITL's
airframes into a directory for a user to edit; the same files `swarm demo` and the docs use."""

from __future__ import annotations

from pathlib import Path

from swarm.errors import UserError

NAME = "examples"
ORDER = 6
HELP = "write the example scenarios, deployments, sweeps and airframes into DIR to edit (or --list them)"


def add_arguments(p):
    p.add_argument("dir", nargs="?", help="directory to write into (created if missing)")
    p.add_argument("--list", action="store_true", help="list the packaged examples, write nothing")
    p.add_argument("--force", action="store_true", help="overwrite files already in DIR")


def run(args) -> int:
    from swarm.bundled import DEMO_EXAMPLE, shipped_files, write_examples

    if args.list:
        for name in shipped_files():
            print(name)
        return 0
    if not args.dir:
        raise UserError("give a directory to write the examples into (swarm examples DIR), or --list")
    dest = Path(args.dir)
    written = write_examples(dest, force=args.force)
    groups: dict[str, int] = {}
    for path in written:
        top = path.relative_to(dest).parts[0]
        groups[top] = groups.get(top, 0) + 1
    print(f"swarm examples: wrote {len(written)} files to {dest}: "
          + ", ".join(f"{k}/ ({v})" for k, v in groups.items()))
    print(f"  try: swarm check {dest / 'paper' / 'fig4_hexagon_2d.yaml'}")
    print(f"       swarm simulate {dest / 'paper' / 'fig4_hexagon_2d.yaml'} --out runs/fig4")
    print(f"       swarm demo --config {dest / DEMO_EXAMPLE}")
    print(f"  {dest / 'airframes'}/: the SITL's airframe and controller files; a config's `airframe:` or "
          "`gains:` takes such a YAML path (relative to the working directory)")
    return 0
