"""ArduCopter's numbers, as the ground station uses them (one table; the SITL keeps its own, as the
vehicle's side of the wire, and both are tested against pymavlink's ``mavutil.mode_mapping_acm``).

Sources: ArduCopter ``mode.h`` (``enum class Number``) for the custom modes; ``GCS_MAVLINK.cpp``
``magic_force_disarm_value`` for the force code; the parameters ArduCopter reads for the GCS failsafe
(``FS_GCS_ENABLE``, ``FS_GCS_TIMEOUT``), the GUIDED velocity timeout (``GUID_TIMEOUT``) and the GCS
it accepts overrides from (``SYSID_MYGCS``).
"""
from __future__ import annotations

COPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9,
                "BRAKE": 17}
MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}
LAND = COPTER_MODES["LAND"]
#: COMPONENT_ARM_DISARM param2 that disarms in flight (GCS_MAVLINK::magic_force_disarm_value)
FORCE_CODE = 21196
#: type_mask for velocity + yaw (position, acceleration and yaw rate ignored)
MASK_VELOCITY_YAW = 0b0000_1001_1100_0111
#: type_mask for position + yaw
MASK_POSITION_YAW = 0b0000_1001_1111_1000
#: FS_GCS_ENABLE value the ground station sets: 5 = LAND on GCS loss (ArduCopter events.cpp)
FS_GCS_LAND = 5.0


def failsafe_parameters(gcs_timeout: float, guided_timeout: float, gcs_sysid: int) -> dict[str, float]:
    """The parameters (name -> value) that make a vehicle land by itself when the ground station is
    gone and stop when its velocity setpoints stop."""
    return {"FS_GCS_ENABLE": FS_GCS_LAND, "FS_GCS_TIMEOUT": float(gcs_timeout), "GUID_TIMEOUT": float(guided_timeout),
            "SYSID_MYGCS": float(gcs_sysid)}
