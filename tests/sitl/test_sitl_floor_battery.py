"""Floor contact and battery model."""
from __future__ import annotations

import numpy as np

from sitl.config import Airframe
from sitl.vehicles import VehicleBank

AF = Airframe.load()


def test_disarmed_vehicle_rests_on_floor():
    b = VehicleBank(2, initial_positions=[[0, 0, 0], [1, 0, 0]])
    b.run_for(3.0)
    assert np.all(b.pos[:, 2] == 0.0) and np.all(b.vel == 0.0)
    assert np.all(b.landed)


def test_dropped_vehicle_never_goes_below_floor_and_stays():
    b = VehicleBank(1, initial_positions=[[0, 0, 0.5]])
    zmin = 1.0
    for _ in range(1000):
        b.step(1)
        zmin = min(zmin, b.pos[0, 2])
    assert zmin == 0.0
    assert b.pos[0, 2] == 0.0 and b.vel[0, 2] == 0.0


def test_armed_on_floor_below_hover_thrust_stays_then_lifts_off():
    b = VehicleBank(1, initial_positions=[[0, 0, 0]])
    b.arm()  # holds z = 0: thrustBase (36000) < hover PWM, so it sits
    b.run_for(2.0)
    assert b.pos[0, 2] == 0.0
    b.set_position_target(0, [0, 0, 0.5])
    b.run_for(3.0)
    assert 0.4 < b.pos[0, 2] < 0.7 and not b.landed[0]


def test_battery_voltage_monotone_and_charge_bookkeeping():
    b = VehicleBank(1, initial_positions=[[0, 0, 0]])
    v_idle = b.battery_voltage[0]
    b.arm()
    b.set_position_target(0, [0, 0, 1.0])
    b.run_for(10.0)
    volts, rem, cur = [], [], []
    for _ in range(30):
        b.run_for(1.0)
        volts.append(b.battery_voltage[0])
        rem.append(b.battery_remaining[0])
        cur.append(b.battery_current[0])
    volts, rem, cur = map(np.array, (volts, rem, cur))
    assert np.all(np.diff(volts) < 0) and volts[0] < v_idle
    assert np.all(np.diff(rem) < 0)
    # charge counted = integral of current: 30 s at the measured current
    drop = (rem[0] - rem[-1]) / 100 * AF.battery.capacity_ah * 3600
    assert abs(drop / (cur[1:].mean() * 29.0) - 1) < 0.01
    # hover electrical motor power equals the calibration (hover_current - avionics) * hover_current_voltage
    bat = AF.battery
    p_motor = (cur[-1] - bat.avionics_current_a) * volts[-1]
    assert abs(p_motor / ((bat.hover_current_a - bat.avionics_current_a) * bat.hover_current_voltage) - 1) < 0.01
    # sag = I R
    ocv = np.interp(1 - (100 - rem[-1]) / 100, bat.ocv_soc, bat.ocv_voltage)
    assert abs(ocv - volts[-1] - cur[-1] * bat.internal_resistance) < 1e-3


def test_airframe_yaml_values_all_have_sources():
    import yaml

    from sitl.config import AIRFRAME_DIR

    d = yaml.safe_load((AIRFRAME_DIR / "crazyflie21.yaml").read_text())

    def walk(x):
        if isinstance(x, dict):
            if "value" in x or "soc" in x:
                assert x.get("source"), x
            for v in x.values():
                walk(v)

    walk(d)
    assert AF.mass == 0.029 and AF.arm_length == 0.046 and AF.thrust_max_per_motor == 0.1125
