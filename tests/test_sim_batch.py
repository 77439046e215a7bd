"""exo_rt.sim.batch: runs over users, loads, gait and controller settings on a process pool, with
the daemon's own controller (real plant, real Pinocchio models, real worker processes)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from exo_rt.loop.config import ConfigError, load_config, parse_config
from exo_rt.model.anthropometry import User
from exo_rt.resources import resolve_config
from exo_rt.sim.batch import (Case, LoadCase, RunSpec, load_p, pipeline_from_config, run, run_many,
                              trial_scenario)

BENCH = resolve_config("exo7-bench-fd")
VIRTUAL = resolve_config("exo7-virtual")


def _doc(path=BENCH):
    return tomllib.loads(path.read_text())


def _spec(case=Case(), **kw):
    kw.setdefault("seconds", 0.3)
    kw.setdefault("settle_seconds", 0.1)
    return RunSpec("exo7-adaptive", case, config=kw.pop("config", _doc()), config_dir=str(BENCH.parent), **kw)


def test_trial_pipeline_is_the_daemons_bit_for_bit():
    """The sweep's controller is the one the daemon builds from the same config (positive
    control: another K_d gives other setpoints)."""
    from exo_rt.loop.daemon import Daemon
    from exo_rt.sim.scenarios import get

    doc = _doc(VIRTUAL)
    doc["controller"] = _doc()["controller"]  # the bench's ls_safeguarded settings
    cfg = parse_config(doc, VIRTUAL.parent, VIRTUAL)
    daemon = Daemon(cfg)  # builds its pipeline; opens no bus
    other_doc = _doc(VIRTUAL)
    other_doc["controller"] = {**_doc()["controller"], "impedance": {"Md": 0.5, "Cd": 10.0, "Kd": 60.0}}
    mine = pipeline_from_config(cfg, daemon.robot)
    other = pipeline_from_config(parse_config(other_doc, VIRTUAL.parent), daemon.robot)
    plant = get("exo7-adaptive").make_plant(daemon.robot, 3)
    plant.reset(0.0)
    for p in (daemon.pipeline, mine, other):
        p.reset()
    differs = False
    for _ in range(300):
        meas = plant.sense()
        a = daemon.pipeline.step(meas).u_applied.copy()
        b = mine.step(meas).u_applied.copy()
        c = other.step(meas).u_applied
        np.testing.assert_array_equal(a, b)
        differs |= not np.array_equal(a, c)
        plant.step(a, 1e-3)
    assert differs


def test_case_enters_the_plant():
    tall = User("tall", 1.95, 92.0)
    load = LoadCase("pick-up", load_p(20, 0.4, 0.3), 0.3, load_p(45, 0.9, 0.3))
    sc, law = trial_scenario(_spec(Case(tall, load, speed_scale=1.2, seed=4)))
    assert law == "ls_safeguarded"
    prof = sc.plant["profile"]
    assert prof.stride_period == pytest.approx(1.1 * math.sqrt(1.95 / 1.75))
    assert prof.period == pytest.approx(prof.stride_period / 1.2)
    assert prof.torso_swing == pytest.approx(math.radians(3.0))  # the scenario's walking kept
    from plant_emulator.physics.cuffs import EXO7_CUFFS
    np.testing.assert_allclose(sc.plant["cuffs"].k, np.array(EXO7_CUFFS.k) * (1.95 / 1.75) ** 2)
    assert sc.plant["p_true"] == pytest.approx((20, 0.4, 6.0, 1.8))
    assert sc.load_changes == ((0.3, pytest.approx((45, 0.9, 13.5, 4.05))),)
    # the reference user and no load: the scenario's own plant
    ref, _ = trial_scenario(_spec())
    assert ref.plant["profile"].stride_period == 1.1 and "cuffs" not in ref.plant


def test_pool_equals_one_process_and_uses_several():
    cases = [Case(User("short", 1.58, 57.0), seed=1),
             Case(User("tall", 1.92, 95.0), LoadCase("b30", load_p(30, 0.6, 0.32)), seed=2)]
    specs = [_spec(c, tag=i) for i, c in enumerate(cases)]
    one = run_many(specs, workers=1, with_reference=True)
    two = run_many(specs, workers=2, with_reference=True)
    assert [o.tag for o in two] == [0, 1]
    for a, b in zip(one, two):
        assert a.error is None and b.error is None, (a.error, b.error)
        for k, v in a.metrics.items():
            assert (b.metrics[k] == v) or (isinstance(v, float) and math.isnan(v) and math.isnan(b.metrics[k])), k
    assert len({o.pid for o in two}) == 2 and two[0].pid != one[0].pid
    m = two[1].metrics
    assert 0.0 < m["interface_ratio_max"] < 1.0  # the controller beats dragging the robot
    assert 0.0 < m["effort_ratio_max"] < 1.0
    assert m["user_torque_rms.torso"] > 0
    # the heavier, taller user needs more torque to walk unassisted than the short one
    assert m["user_torque_rms.hip_l"] > one[0].metrics["user_torque_rms.hip_l"]


def test_a_refused_setting_is_an_error_of_that_run_not_of_the_batch():
    bad = _doc()
    bad["controller"]["impedance"]["Kd"] = -5.0
    out = run_many([_spec(config=bad, tag="bad"), _spec(tag="ok", seconds=0.2)], workers=1)
    assert "ImpedanceParams.Kd" in out[0].error and out[0].metrics == {}
    assert out[1].error is None and out[1].metrics["stable"] is True
    with pytest.raises(ConfigError, match="controller"):
        parse_config(bad, BENCH.parent)


def test_onedof_without_daemon_config():
    """The 1-DOF model has no daemon config: its scenario's controller with overrides."""
    base = run(RunSpec("paper-1dof", law="proposed", seconds=1.0, settle_seconds=0.2))
    soft = run(RunSpec("paper-1dof", law="proposed", seconds=1.0, settle_seconds=0.2,
                       controller={"impedance": {"Kd": 20.0}}))
    assert base.error is None and soft.error is None
    assert base.metrics["stable"] and soft.metrics["stable"]
    assert soft.metrics["interface_rms.mass"] != base.metrics["interface_rms.mass"]
    with pytest.raises(ValueError, match="walking"):
        trial_scenario(RunSpec("paper-1dof", Case(User("u", 1.8, 80.0))))


def test_shipped_bench_config_loads():
    assert load_config(BENCH).controller.law == "ls_safeguarded"


def test_daemon_config_takes_the_adaptation_filter():
    """[controller.adaptation.filter] (eqs. 34-35) reaches the law; bad entries name the key."""
    from exo_rt.control.filters import FilterParams

    doc = _doc()
    doc["controller"]["adaptation"]["filter"] = {"a": 4.0, "lambda1": 6.0}
    cfg = parse_config(doc, BENCH.parent)
    assert cfg.controller.adaptation["filter"] == FilterParams(4.0, 6.0, 12.0)
    law = pipeline_from_config(cfg, __import__("exo_rt.model", fromlist=["load_exo7"]).load_exo7()).law
    assert law.adaptation.settings.filter == FilterParams(4.0, 6.0, 12.0)
    for bad, key in (({"a": 0.0}, "controller.adaptation.filter.a"),
                     ({"lam": 1.0}, "controller.adaptation.filter: unknown key")):
        doc["controller"]["adaptation"]["filter"] = bad
        with pytest.raises(ConfigError, match=key):
            parse_config(doc, BENCH.parent)
