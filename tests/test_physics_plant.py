"""Plant: forward dynamics, cuffs, actuators, end-stops, uncontrolled exo7, determinism."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import load_exo7, load_onedof
from plant_emulator.physics import (
    EXO7_CUFFS,
    CuffConfig,
    Plant,
    PlantConfig,
    SensorConfig,
    StandingProfile,
)

DT = 1e-3


@pytest.fixture(scope="module")
def exo7():
    return load_exo7()


@pytest.fixture(scope="module")
def onedof():
    return load_onedof()


def test_uncontrolled_exo7_with_load_stays_bounded(exo7) -> None:
    plant = Plant(exo7, PlantConfig(sensors=SensorConfig.ideal()), seed=0)
    plant.reset(0.0)
    u = np.zeros(7)
    f_peak = np.zeros(7)
    dev_peak = np.zeros(7)
    for _ in range(5000):
        plant.step(u, DT)
        tr = plant.truth
        f_peak = np.maximum(f_peak, np.abs(tr.f_true))
        dev_peak = np.maximum(dev_peak, np.abs(tr.q - tr.q_user))
    assert plant.t == pytest.approx(5.0)
    assert np.all(np.isfinite(tr.q))
    # The user carries the unpowered robot and its 50 kg backpack through the straps: the
    # robot follows within a few degrees, and the torso strap carries the largest moment.
    assert np.max(np.rad2deg(dev_peak)) < 6.0, np.rad2deg(dev_peak)
    assert np.argmax(f_peak) == 0 and 20.0 < f_peak[0] < 300.0, f_peak
    assert np.all(f_peak[1:] > 1.0)  # every cuff works
