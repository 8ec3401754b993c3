"""The vehicles behind one interface (`base.Fleet`), one backend a subpackage, loaded by name.

`make_fleet` picks the backend from the deployment's ``vehicles`` section (each vehicle's link key:
``mavlink:`` today; ``crtp:`` when the Crazyflie backend lands) and imports it only then, so a run
never imports a protocol library it does not fly.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from swarm.vehicles.base import Fleet


def make_fleet(names: Sequence[str], vehicles: Mapping[str, Any], *, gcs_sysid: int, signing_key: bytes | None = None,
               gcs_compid: int = 190) -> Fleet:
    """The fleet of a deployment's parsed ``vehicles`` section (agent name -> link config), in ``names`` order."""
    from swarm.vehicles.mavlink.fleet import MavlinkFleet

    return MavlinkFleet(names, vehicles, gcs_sysid=gcs_sysid, gcs_compid=gcs_compid, signing_key=signing_key)
