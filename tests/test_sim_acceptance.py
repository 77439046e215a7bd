"""Issue 2's "must be true" items, measured on the real plant and the real pipeline.

Each needed law runs once (module-scoped fixtures); the runs are the scenarios' own settings.
"""

import pytest

from exo_rt.sim.paper import run_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def adaptive(tmp_path_factory):
    return run_scenario("exo7-adaptive", tmp_path_factory.mktemp("adaptive"), seconds=10.5,
                        progress=None, laws=["ls_safeguarded"], make_figures=False)["runs"]


@pytest.fixture(scope="module")
def no_control(tmp_path_factory):
    return run_scenario("exo7-no-control", tmp_path_factory.mktemp("nc"), seconds=10.5,
                        progress=None, make_figures=False)["runs"]["no_control"]


@pytest.fixture(scope="module")
def singular(tmp_path_factory):
    return run_scenario("exo7-singular", tmp_path_factory.mktemp("sing"), seconds=6.0,
                        progress=None, make_figures=False)["runs"]


def test_adaptive_identifies_the_combinations_within_5_percent(adaptive):
    r = adaptive["ls_safeguarded"]
    assert r["stable"]
    names = {x["combination"] for x in r["identified"]}
    assert names == {"j_l + h_g^2 m_l", "h_g m_l"}
    for x in r["identified"]:  # p̂ at t = 10.5 s
        assert x["rel_error"] is not None and x["rel_error"] <= 0.05, x


def test_adaptive_interface_and_tracking(adaptive, no_control):
    r = adaptive["ls_safeguarded"]
    assert all(ref > 0 for ref in no_control["interface_moment_rms"])
    for link, got, ref in zip(r["links"], r["interface_moment_rms"], no_control["interface_moment_rms"]):
        assert got <= 0.10 * ref, (link, got, ref)
    assert r["tracking_unit"] == "deg"
    assert max(r["tracking_rms_deg"]) <= 0.5


def test_singular_lu_meng_blows_up_where_M_hat_goes_singular(singular):
    """Lu-Meng after the load is removed (2 s): unstable, and its estimate crosses the singular
    value −I_torso_robot and runs away past it (M̂ indefinite), cond(M̂) far above the LS laws'.

    Measured (seed 0, the generic and the compiled path alike, at every commit since this test
    was written): the effort bound breaks first, at 2.106 s (|u_d| 346 -> 1872, 0.1 s after the
    load drop, ĵ still +9.4), the crossing follows at 3.85-3.91 s; the 1 kHz samples step across
    det M̂ = 0 (ĵ moves ~0.2 kg m² per ms there), so cond at the crossing sample is ~500 and the
    sampled maximum over 6 s is 4.7e4 (generic) / 2.7e5 (compiled), never the 1e6 the first
    version of this test asserted within 0.5 s of the crossing; and the run-away's size at 6 s
    depends on the rounding (min ĵ -706 generic, -4627 compiled)."""
    lm = singular["lu_meng"]
    assert not lm["stable"] and lm["blow_up_seconds"] is not None
    s = lm["singular"]
    assert s["singular_value"] == pytest.approx(-0.55, abs=0.01)
    assert s["crossing_seconds"] is not None and 2.0 < s["crossing_seconds"] < 6.0
    assert 2.0 < lm["blow_up_seconds"] <= s["crossing_seconds"]
    assert s["min_estimate"] < -100.0  # > 180 x past the singular value: the estimate runs away
    assert lm["cond_M_hat"]["max"] > 1e4
    for law in ("ls_paper", "ls_safeguarded"):
        r = singular[law]
        assert r["stable"], law
        assert r["singular"]["crossing_seconds"] is None
        assert r["cond_M_hat"]["max"] < 1e4


def test_load_change_safeguarded_reconverges_within_3_s(tmp_path):
    r = run_scenario("exo7-load-change", tmp_path, progress=None, laws=["ls_safeguarded"],
                     make_figures=False)["runs"]["ls_safeguarded"]
    assert r["stable"]
    # measured 2.02 s (seed 0): applied-torque ε, covariance-metric projection, reset on change
    assert r["reconverge_seconds"] is not None and r["reconverge_seconds"] <= 3.0
