"""Scenario data (exo_rt.scenario_data): one definition, no plant_emulator <-> exo_rt.sim cycle,
per-robot lookup, and the emulator's and the simulator's plants built from the same data."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from exo_rt import scenario_data
from exo_rt.model import load_robot


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint('\\n'.join(sys.modules))"],
                         capture_output=True, text=True, check=True, timeout=120)
    return set(out.stdout.split())


def test_scenario_data_imports_nothing_of_the_project():
    mods = _modules_after("import exo_rt.scenario_data")
    ours = {m for m in mods if m.startswith(("exo_rt.", "plant_emulator", "pinocchio"))}
    assert ours == {"exo_rt.scenario_data"}, ours


def test_emulator_does_not_import_the_simulator():
    """The cycle plant_emulator <-> exo_rt.sim is broken: the emulator's process modules import
    no exo_rt.sim module; the positive control (the simulator's scenarios) does, and imports the
    emulator's scenario module (the one plant builder)."""
    emu = _modules_after("import plant_emulator.scenario, plant_emulator.runner, plant_emulator.cli")
    assert "plant_emulator.scenario" in emu and "exo_rt.scenario_data" in emu
    assert not {m for m in emu if m.startswith("exo_rt.sim")}, sorted(m for m in emu if m.startswith("exo_rt.sim"))
    sim = _modules_after("import exo_rt.sim.scenarios")
    assert "exo_rt.sim.scenarios" in sim and "plant_emulator.scenario" in sim


def test_every_scenario_names_a_shipped_robot_and_its_joints():
    from exo_rt.model import robot_names
    for s in scenario_data.SCENARIOS.values():
        assert s.robot in robot_names(), s.name
        joints = load_robot(s.robot).joint_names
        assert set(s.plot_joints) <= set(joints), s.name
        for t, p in s.load_changes:
            assert t > 0 and len(p) == 4


def test_find_per_robot():
    assert scenario_data.find("adaptive", "hk4").name == "hk4-adaptive"
    assert scenario_data.find("hk4-adaptive", "hk4").name == "hk4-adaptive"
    assert scenario_data.find("walking", "exo7").name == "exo7-known"
    assert scenario_data.find("walking", "hk4").name == "hk4-adaptive"
    with pytest.raises(ValueError, match="is for robot 'exo7', not 'hk4'"):
        scenario_data.find("exo7-singular", "hk4")
    with pytest.raises(ValueError, match="hk4-no-control"):
        scenario_data.find("singular_inertia", "hk4")
    assert "hk4-adaptive" not in scenario_data.paper_names()
    assert {"paper-1dof", "exo7-adaptive"} <= set(scenario_data.paper_names())


@pytest.mark.parametrize("robot_name", ["exo7", "hk4"])
def test_emulator_and_simulator_build_the_same_plant(robot_name):
    """The emulator's `plant_config` for "walking" and the simulator's scenario give plants that
    step bit for bit alike (same data, one builder)."""
    from exo_rt.sim import scenarios
    from plant_emulator.config import ScenarioConfig
    from plant_emulator.physics import Plant
    from plant_emulator.scenario import plant_config

    robot = load_robot(robot_name)
    data = scenario_data.find("walking", robot_name)
    emu = Plant(robot, plant_config(robot, ScenarioConfig(name="walking")), seed=3)
    sim = scenarios.get(data.name).make_plant(robot, seed=3)
    u = np.zeros(robot.nv)
    for p in (emu, sim):
        p.reset(0.0)
        for _ in range(50):
            p.step(u, 1e-3)
    assert emu.truth.t == sim.truth.t
    assert np.array_equal(emu.truth.q, sim.truth.q) and np.array_equal(emu.truth.f_true, sim.truth.f_true)
    assert np.array_equal(emu.sense().q0, sim.sense().q0)
    assert np.any(emu.truth.q != 0.0)  # it moved: the comparison is not of two idle plants


def test_standing_posture_from_gait_sources():
    from plant_emulator.scenario import STANDING_POSTURE, standing_posture
    np.testing.assert_array_equal(np.abs(standing_posture(load_robot("exo7"))), np.abs(STANDING_POSTURE))
    np.testing.assert_allclose(standing_posture(load_robot("hk4")),
                               [math.radians(x) for x in (-10.0, 10.0, -10.0, 10.0)])
