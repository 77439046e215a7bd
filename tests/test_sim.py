"""Offline simulator, scenarios, metrics.json and the CLI (real plant, real laws)."""

import dataclasses
import json

import numpy as np
import pytest

from exo_rt import cli
from exo_rt.sim import scenarios
from exo_rt.sim.paper import run_scenario
from exo_rt.sim.simulator import run_law

REQUIRED = {"stable", "joints", "interface_moment_rms", "interface_moment_peak", "tracking_rms_deg",
            "tracking_peak_deg", "actuator_peak", "p_hat_final", "p_true", "identified",
            "cond_M_hat", "user_deviation_rms_deg"}


def test_unknown_scenario_is_named():
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*paper-1dof"):
        scenarios.get("nope")


def test_every_issue_scenario_exists():
    for name in ("paper-1dof", "exo7-known", "exo7-adaptive", "exo7-singular", "exo7-load-change",
                 "exo7-no-control"):
        assert scenarios.get(name).name == name


def test_paper_1dof_proposed_needs_less_interface_force(tmp_path):
    doc = run_scenario("paper-1dof", tmp_path, seconds=8.0, progress=None)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["scenario"] == "paper-1dof" and set(on_disk["runs"]) == {"proposed", "common", "no_control"}
    for r in on_disk["runs"].values():
        assert REQUIRED <= set(r)
    p, c = doc["runs"]["proposed"], doc["runs"]["common"]
    assert p["stable"] and c["stable"]
    # Same plant, same user, same cuff: the paper's section 2.2 claim, measured.
    assert p["interface_moment_rms"][0] < c["interface_moment_rms"][0]
    assert p["interface_moment_peak"][0] < c["interface_moment_peak"][0]
    assert (tmp_path / "onedof.png").stat().st_size > 1000


def test_exo7_short_run_reports_identification_and_load_change(tmp_path):
    doc = run_scenario("exo7-load-change", tmp_path, seconds=0.3, progress=None,
                       laws=["ls_safeguarded"], make_figures=False)
    r = doc["runs"]["ls_safeguarded"]
    assert r["joints"][0] == "torso" and len(r["interface_moment_rms"]) == 7
    assert {x["combination"] for x in r["identified"]} <= {"j_l + h_g^2 m_l", "h_g m_l"}
    assert "reconverge_seconds" in r and r["p_true"] == [50.0, 1.0, 16.0, 5.12]


def test_cli_rejects_bad_scenario_and_seconds(tmp_path, capsys):
    assert cli.main(["sim", "--scenario", "bogus", "--out", str(tmp_path)]) == 2
    assert "unknown scenario 'bogus'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sim", "--scenario", "paper-1dof", "--out", str(tmp_path), "--seconds", "-3"])
    assert "--seconds must be finite and > 0" in capsys.readouterr().err


def test_sim_robot_option_selects_the_robots_scenarios(tmp_path, capsys):
    out = tmp_path / "hk4"
    assert cli.main(["sim", "--robot", "hk4", "--scenario", "no-control", "--seconds", "0.3",
                     "--out", str(out), "--no-figures", "--quiet"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scenario"] == "hk4-no-control"
    assert doc["runs"]["no_control"]["joints"] == ["hip_l", "knee_l", "hip_r", "knee_r"]
    assert "hk4-no-control no_control: stable=True" in capsys.readouterr().out
    assert cli.main(["sim", "--robot", "hk4", "--scenario", "exo7-singular", "--out", str(out)]) == 2
    assert "is for robot 'exo7', not 'hk4'" in capsys.readouterr().err
    assert cli.main(["sim", "--robot", "nobot", "--scenario", "adaptive", "--out", str(out)]) == 2
    assert "no shipped robot 'nobot'" in capsys.readouterr().err


def test_robots_command_lists_the_shipped_robots(capsys):
    assert cli.main(["robots"]) == 0
    names = capsys.readouterr().out.split()
    assert {"exo7", "hk4", "onedof"} <= set(names) and names == sorted(names)
    assert cli.main(["robots", "hk4"]) == 0
    text = capsys.readouterr().out
    assert "hip_l_motor" in text and "identified: m_l, j_l + h_g^2 m_l, h_g m_l" in text
    assert cli.main(["robots", "./no/such/robot"]) == 2
    assert "robot description not found" in capsys.readouterr().err


def _same_trace(a, b):
    ta, tb = a.trace, b.trace
    assert (ta.k, a.stopped_early) == (tb.k, b.stopped_early)
    for name in ("t", "_block", "cond_M_hat", "eps_norm", "limited"):
        x, y = getattr(ta, name)[:ta.k], getattr(tb, name)[:tb.k]
        assert np.array_equal(x, y, equal_nan=x.dtype != bool), name


@pytest.mark.parametrize("name,law,seconds,change", [
    ("paper-1dof", "proposed", 0.4, None),
    ("exo7-load-change", "ls_safeguarded", 0.25, 0.1),   # a load change inside the run
    ("exo7-adaptive", "lu_meng", 0.15, None),            # cond(M̂) from the law's diagnostics
])
def test_compiled_loop_equals_the_generic_loop_bit_for_bit(name, law, seconds, change):
    sc = scenarios.get(name)
    if change is not None:
        sc = dataclasses.replace(sc, load_changes=((change, sc.load_changes[0][1]),))
    a = run_law(sc, law, seconds=seconds, progress=None, compiled_loop=False)
    b = run_law(sc, law, seconds=seconds, progress=None)
    assert b.trace.k == round(seconds / sc.dt)
    _same_trace(a, b)
    if change is not None:
        assert not np.array_equal(b.trace.p_true[0], b.trace.p_true[b.trace.k - 1])


def test_compiled_trace_row_flags_limits_and_escapes():
    from exo_rt.sim.compiled_trace import ESCAPED, LIMITED, CompiledRecorder
    from exo_rt.sim.trace import Trace
    sc = scenarios.get("exo7-adaptive")
    robot = sc.make_robot()
    plant, pipe = sc.make_plant(robot, 0), sc.make_pipeline(robot, sc.make_law("ls_safeguarded", robot))
    plant.reset(0.0)
    pipe.reset()
    tr = Trace(4, robot.nv, len(robot.link_names), robot.n_load_params)
    lo, hi = robot.joint_limits[:, 0] - 0.5, robot.joint_limits[:, 1] + 0.5
    rec = CompiledRecorder.build(tr, plant, pipe, lo, hi)
    assert rec is not None
    pipe.step(plant.sense())
    pipe.limiter.flags.block[...] = False
    assert rec.record(0, plant.t) == 0          # positive control: in range, no flag
    ref = Trace(1, robot.nv, len(robot.link_names), robot.n_load_params)
    ref.record(plant.truth, plant.sense(), pipe.out)
    assert np.array_equal(tr._block[0], ref._block[0], equal_nan=True)
    pipe.limiter.flags.block[2, 3] = True       # one saturated actuator
    assert rec.record(1, plant.t) == LIMITED and tr.limited[1]
    plant._q[5] = hi[5] + 1e-9
    assert rec.record(2, plant.t) == LIMITED | ESCAPED
    pipe.limiter.flags.block[...] = False
    plant._q[5] = np.nan
    assert rec.record(3, plant.t) == ESCAPED and tr.k == 4
