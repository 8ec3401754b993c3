"""ArduCopter's flight-mode numbers are written twice on purpose: once for the ground station
(swarm/vehicles/mavlink/ardupilot.py) and once for the simulated vehicle (sitl/mavlink/constants.py),
the two sides of the wire, which never import each other (a shared table would let one wrong number
pass every test on both sides). Both are checked here against a third, independent table: pymavlink's
own ArduCopter mapping (mavutil.mode_mapping_acm, from ArduCopter's mode.h)."""
import pytest
from pymavlink import mavutil

from sitl.mavlink import constants as sitl_modes
from swarm.vehicles.mavlink import ardupilot

pytestmark = pytest.mark.unit


def test_the_ground_stations_mode_numbers_are_arducopters():
    acm = mavutil.mode_mapping_acm
    assert ardupilot.COPTER_MODES, "empty table"
    for name, number in ardupilot.COPTER_MODES.items():
        assert acm[number] == name, (name, number, acm.get(number))
    assert ardupilot.MODE_NAMES == {v: k for k, v in ardupilot.COPTER_MODES.items()}
    assert ardupilot.LAND == 9


def test_the_simulated_vehicles_mode_numbers_are_arducopters():
    acm = mavutil.mode_mapping_acm
    for number, name in sitl_modes.MODE_NAMES.items():
        assert acm[number] == name, (number, name, acm.get(number))
    for name in ("STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE"):
        assert sitl_modes.MODE_NAMES[getattr(sitl_modes, name)] == name


def test_both_sides_agree_on_every_mode_the_ground_station_uses():
    for name, number in ardupilot.COPTER_MODES.items():
        assert sitl_modes.MODE_NAMES[number] == name
