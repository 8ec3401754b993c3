"""Fly the real `FlightDaemon` on the in-process fleet (swarm/sim/fleet.py): the SITL's vehicles and
ArduCopter logic in this process, simulated time, no sockets; a flight of ~20 simulated seconds takes
~1-2 s. Faults and operator input are scheduled in simulated time (`InProcessWorld.at`)."""
from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from swarm.config.load import load_sitl_spec
from swarm.config.scenario import load_scenario
from swarm.errors import UserError
from swarm.flight.daemon import FlightDaemon
from swarm.sim.fleet import InProcessFleet, InProcessWorld, in_process

ROOT = Path(__file__).resolve().parents[2]
TRIANGLE = ROOT / "configs" / "sitl" / "experiment_triangle_2d.yaml"
#: a short flight: simultaneous takeoff, hover 0.5 s, start positions above the takeoff points (the
#: flight there is the 1 s of holding still the phase asks for), 4 s of formation
SHORT = {"flight": {"hover_time": 0.5, "duration": 4.0, "takeoff": "simultaneous", "start_timeout": 20.0,
                    "start_positions": {1: [0.0, -0.4, 1.0], 2: [1.0, -0.4, 1.0], 3: [0.5, 0.3, 1.0]}}}


def merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


@dataclass
class Flight:
    summary: dict | None
    events: list[dict]
    world: InProcessWorld
    fleet: InProcessFleet
    daemon: FlightDaemon
    error: BaseException | None

    def kinds(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]

    def first(self, kind: str, contains: str = "") -> dict:
        for e in self.events:
            if e["kind"] == kind and contains in e.get("text", ""):
                return e
        raise AssertionError(f"no {kind!r} event containing {contains!r}: "
                             f"{[(e['kind'], e.get('text')) for e in self.events if e['kind'] != 'ack']}")

    def phase_t(self, text: str) -> float:
        return self.first("phase", text)["t"]


def fly(tmp_path: Path, overrides: dict | None = None,
        setup: Callable[[InProcessWorld, FlightDaemon], None] | None = None,
        base: Path = TRIANGLE, short: bool = True, **daemon_kw) -> Flight:
    """The deployment ``base`` with ``SHORT`` (if ``short``) and ``overrides`` deep-merged, flown in
    process; ``setup(world, daemon)`` schedules faults before the run. A UserError (a refusal) or any
    exception is caught and returned with what was recorded."""
    doc = yaml.safe_load(base.read_text())
    doc = merge(merge(doc, SHORT) if short else doc, overrides or {})
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = tmp_path / "deployment.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    kw = in_process(load_sitl_spec(cfg))
    d = FlightDaemon(load_scenario(cfg), tmp_path / "run", status=False, **kw, **daemon_kw)
    world = kw["fleet"].world
    if setup is not None:
        setup(world, d)
    summary, error = None, None
    try:
        summary = d.run()
    except (UserError, Exception, KeyboardInterrupt) as e:  # noqa: BLE001 - the test asserts what happened
        error = e
        summary = d.summary or None
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    return Flight(summary, events, world, kw["fleet"], d, error)


def run_t(f: Flight, world_t: float) -> float:
    """A simulated time of the world in the run clock."""
    return world_t - f.daemon.clock.sim0


def world_t(f: Flight, t_run: float) -> float:
    return t_run + f.daemon.clock.sim0


def all_down(world: InProcessWorld) -> bool:
    """Every vehicle on the floor (truth) and disarmed."""
    return bool(np.all(world.bank.pos[:, 2] < 0.05)) and not any(c.armed for c in world.copters)
