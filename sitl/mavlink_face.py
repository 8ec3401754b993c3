"""The older import path of the SITL's MAVLink face: it now lives in the `sitl.mavlink` package
(constants, copter, codec, commands, telemetry, face); the names other modules and tests import stay here."""
from __future__ import annotations

from .mavlink.codec import MAX_DATAGRAM, PEER_TIMEOUT, SIGNING_EPOCH, UNSIGNED_OK, signing_timestamp  # noqa: F401
from .mavlink.commands import (  # noqa: F401
    ACC_IGNORE, FORCE_ARM_CODE, FORCE_DISARM_CODE, FORCE_SET, MAX_SANE_VEL, POS_IGNORE, REBOOT_WHILE_ARMED_CODE,
    VEL_IGNORE, YAW_IGNORE, YAW_RATE_IGNORE,
)
from .mavlink.constants import (  # noqa: F401
    ACCEPTED, ALT_HOLD, ARMABLE_MODES, AUTO, BATT_FS_ACTIONS, BRAKE, DENIED, FAILED, GCS_FS_ACTIONS, GUIDED,
    GUIDED_FLAG_MODES, LAND, LOITER, MODE_NAMES, P_INT8, P_INT16, P_INT32, P_REAL32, PARAM_TABLE, RTL, STABILIZE,
    SUPPORTED_MODES, TEMP_REJECTED, UNSUPPORTED,
)
from .mavlink.copter import LAND_DETECT_S, MAX_FIX, Copter  # noqa: F401
from .mavlink.face import MavlinkVehicle  # noqa: F401
from .mavlink.telemetry import (  # noqa: F401
    CAPABILITIES, DEFAULT_RATES_HZ, EARTH_RADIUS, FLIGHT_SW_VERSION, MSG_IDS, MSG_NAMES, STREAM_GROUPS,
)
