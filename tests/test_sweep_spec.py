"""exo_rt.sweep.spec and scoring: the sweep file's checks (errors name file and key), the
settings written into a daemon config, worst-case scoring. No Ray here (test_sweep.py)."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import pytest

from exo_rt.loop.config import parse_config
from exo_rt.sweep.scoring import PENALTY, pareto_mask, score_trial
from exo_rt.sweep.spec import Constraint, Objective, SweepError, load_sweep, parse_sweep

BASE = """
[sweep]
base = "exo7-bench-fd"
scenario = "exo7-adaptive"
seconds = 2.0
[settings]
"controller.impedance.Md.torso" = [0.5, 1.0]
"controller.impedance.Kd.hips" = {low = 50.0, high = 200.0, num = 3, log = true}
"controller.adaptation.k_c" = [50.0]
[[users]]
name = "a"
height = 1.6
mass = 60
[[loads]]
name = "b"
mass = 30.0
inertia = 0.5
cog_height = 0.3
[loads.change]
at = 1.0
mass = 10.0
"""


def _parse(text: str, tmp_path: Path):
    p = tmp_path / "sw.toml"
    p.write_text(text)
    return load_sweep(p)


def test_example_and_grid(tmp_path):
    spec = load_sweep("sweep-example")  # the shipped example, by name
    assert spec.n_trials == 18 and len(spec.cases) == 4
    s = _parse(BASE, tmp_path)
    assert s.n_trials == 6 and len(s.cases) == 1
    kd = s.settings[1]
    assert kd.joints == (1, 4) and kd.grid() == pytest.approx((50.0, 100.0, 200.0))
    load = s.cases[0].load
    assert load.p == pytest.approx((30.0, 0.5, 9.0, 2.7)) and load.change_p == pytest.approx((10.0, 0.5, 3.0, 0.9))
    doc = s.config_for({"controller.impedance.Md.torso": 2.0, "controller.impedance.Kd.hips": 80.0,
                        "controller.adaptation.k_c": 30.0})
    imp = doc["controller"]["impedance"]
    assert imp["Md"] == [2.0, 0.3, 0.1, 0.03, 0.3, 0.1, 0.03]
    assert imp["Kd"] == [100.0, 80.0, 100.0, 100.0, 80.0, 100.0, 100.0]
    assert doc["controller"]["adaptation"]["k_c"] == 30.0
    assert s.base_doc["controller"]["impedance"]["Kd"] == 100.0  # the base is not changed
    cfg = parse_config(doc, s.base_path.parent)  # a complete daemon config
    assert cfg.controller.impedance["Kd"][1] == 80.0


@pytest.mark.parametrize("old, new, key", [
    ('"controller.adaptation.k_c" = [50.0]', '"controller.adaptation.kc" = [50.0]',
     "settings.controller.adaptation.kc: unknown setting"),
    ('"controller.adaptation.k_c" = [50.0]', '"controller.adaptation.k_c" = []',
     "settings.controller.adaptation.k_c: empty list"),
    ('{low = 50.0, high = 200.0, num = 3, log = true}', '{low = 200.0, high = 50.0, num = 3}',
     "settings.controller.impedance.Kd.hips: empty range"),
    ('"controller.adaptation.k_c" = [50.0]', '"controller.adaptation.k_c" = [-1.0]',
     "settings.controller.adaptation.k_c: value -1.0 refused by the daemon config"),
    ('"controller.impedance.Md.torso" = [0.5, 1.0]', '"controller.impedance.Md.torso" = [0.0, 1.0]',
     "settings.controller.impedance.Md.torso: value 0.0 refused"),
    ('"controller.impedance.Md.torso"', '"controller.impedance.Md.elbow"', "neither a joint"),
    ('{low = 50.0, high = 200.0, num = 3, log = true}', '{low = 50.0, high = 200.0}',
     "a grid search needs num"),
    ('height = 1.6', 'height = 2.6', "users[0].height"),
    ('mass = 30.0', 'mass = "heavy"', "loads[0].mass"),
    ('at = 1.0', 'at = -1.0', "loads[0].change.at"),
    ('scenario = "exo7-adaptive"', 'scenario = "exo9"', "sweep.scenario: unknown scenario"),
    ('base = "exo7-bench-fd"', 'base = "nope"', "sweep.base"),
    ('seconds = 2.0', 'seconds = 2.0\nsearch = "bayes"', "sweep.search"),
    ('[settings]', '[objective]\nmetric = "comfort"\n[settings]', "objective.metric: unknown metric"),
    ('[settings]', '[constraints]\ntracking_rms_max = {most = 1}\n[settings]', "constraints.tracking_rms_max: unknown key"),
    ('[sweep]', '[swept]\n[sweep]', "unknown key(s) ['swept']"),
])
def test_bad_sweep_files_name_the_key(tmp_path, old, new, key):
    assert old in BASE
    with pytest.raises(SweepError, match=re.escape(key)) as err:
        _parse(BASE.replace(old, new, 1), tmp_path)
    assert str(tmp_path / "sw.toml") in str(err.value)


def test_onedof_sweep_without_base(tmp_path):
    text = """
[sweep]
scenario = "paper-1dof"
[settings]
"controller.impedance.Kd" = [50.0, 100.0]
"""
    s = _parse(text, tmp_path)
    assert s.base_doc is None and s.n_trials == 2 and s.cases[0].user is None
    with pytest.raises(SweepError, match="walking scenario"):
        _parse(text + "[[users]]\nheight = 1.7\nmass = 70\n", tmp_path)
    with pytest.raises(SweepError, match="carries no load"):
        _parse(text + "[[loads]]\nmass = 1.0\ninertia = 0.0\ncog_height = 0.0\n", tmp_path)
    with pytest.raises(SweepError, match="without sweep.base"):
        _parse(text.replace("controller.impedance.Kd", "limits.fraction"), tmp_path)


def test_worst_case_scoring():
    obj = Objective("interface_ratio_max", "min")
    cons = (Constraint("stable", equals=True), Constraint("tracking_rms_max", max=1.0),
            Constraint("reconverge_seconds", max=3.0))
    ok = [{"stable": True, "interface_ratio_max": 0.05, "tracking_rms_max": 0.4},
          {"stable": True, "interface_ratio_max": 0.09, "tracking_rms_max": 0.8, "reconverge_seconds": 2.0}]
    s = score_trial(ok, obj, cons)
    assert s["feasible"] and s["score"] == 0.09 == s["objective_worst"]
    late = ok[:1] + [{**ok[1], "reconverge_seconds": math.nan}]  # never reconverged
    s2 = score_trial(late, obj, cons)
    assert not s2["feasible"] and s2["score"] > PENALTY and "reconverge_seconds" in s2["violated"]
    failed = ok[:1] + [{"error": "ValueError: x"}]
    s3 = score_trial(failed, obj, cons)
    assert not s3["feasible"] and math.isinf(s3["objective_worst"]) and s3["score"] > s2["score"]
    mx = score_trial(ok, Objective("interface_ratio_max", "max"), cons)
    assert mx["objective_worst"] == 0.05
    assert pareto_mask([1, 2, 3, 2], [3, 2, 1, 3]) == [True, True, True, False]


def test_tomllib_reads_the_example_as_shipped():
    from exo_rt.resources import resolve_config

    doc = tomllib.loads(resolve_config("sweep-example").read_text())
    assert doc["sweep"]["base"] == "exo7-bench-fd"
