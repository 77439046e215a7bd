"""exo_rt.model.anthropometry: Winter's table scaled by height and mass, against the paper notes'
own scaled columns and the shipped exo7_user.urdf (real Pinocchio models)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import load_exo7_user
from exo_rt.model.anthropometry import (WINTER_TABLE, AnthropometryError, User, cuff_scale,
                                        scale_model, segments, stride_period)

# anthropometry-and-gait.md, the columns scaled to 75 kg / 1.75 m: mass, L, COM, I_cg
NOTES_75_175 = {"foot": (1.09, 0.266, 0.133, 0.0174), "shank": (3.49, 0.431, 0.186, 0.0589),
                "thigh": (7.50, 0.429, 0.186, 0.1438), "hat": (50.85, 0.504, 0.316, 3.178)}
# exo7 joint order torso, hip_l, knee_l, ankle_l, hip_r, knee_r, ankle_r: the body of each
LINK_SEGMENT = ("hat", "thigh", "shank", "foot", "thigh", "shank", "foot")


def test_reference_user_equals_the_notes_table():
    segs = segments(1.75, 75.0)
    for name, (m, L, com, icg) in NOTES_75_175.items():
        s = segs[name]
        assert s.mass == pytest.approx(m, abs=0.006)
        assert s.length == pytest.approx(L, abs=0.0006)
        assert s.com == pytest.approx(com, abs=0.0006)
        assert s.inertia_cg == pytest.approx(icg, rel=0.003)


def test_table_is_the_whole_body_and_passes_the_parallel_axis_check():
    total = WINTER_TABLE["hat"].mass + 2 * sum(WINTER_TABLE[s].mass for s in ("thigh", "shank", "foot"))
    assert total == pytest.approx(1.0, abs=1e-12)
    for s in segments(1.62, 58.0).values():
        parallel = s.inertia_cg + s.mass * s.com ** 2
        assert s.inertia_proximal == pytest.approx(parallel, rel=0.005)


def test_reference_urdf_is_the_table():
    model = load_exo7_user().model
    segs = segments()
    for j, name in enumerate(LINK_SEGMENT, start=1):
        inertia = model.inertias[j]
        assert inertia.mass == pytest.approx(segs[name].mass, abs=0.006)
        assert np.linalg.norm(inertia.lever) == pytest.approx(segs[name].com, abs=0.0006)
        assert inertia.inertia[1, 1] == pytest.approx(segs[name].inertia_cg, rel=0.003)


def test_scaled_model_is_the_table_of_the_new_user():
    ref = load_exo7_user().model
    h, m = 1.92, 96.0
    model = scale_model(ref, h, m)
    scaled, base = segments(h, m), segments()
    for j, name in enumerate(LINK_SEGMENT, start=1):
        inertia = model.inertias[j]
        # the URDF rounds the table, so compare the ratio to the reference model's own entries
        r0 = ref.inertias[j]
        assert inertia.mass / r0.mass == pytest.approx(scaled[name].mass / base[name].mass, rel=1e-12)
        assert inertia.inertia[1, 1] / r0.inertia[1, 1] == pytest.approx(
            scaled[name].inertia_cg / base[name].inertia_cg, rel=1e-12)
        np.testing.assert_allclose(inertia.lever, r0.lever * h / 1.75, rtol=1e-12)
    knee = model.getJointId("knee_l")
    assert -model.jointPlacements[knee].translation[2] == pytest.approx(0.429 * h / 1.75, rel=1e-12)
    cuff = model.getFrameId("cuff_thigh_l")  # cuffs stay at the same fraction of their segment
    np.testing.assert_allclose(model.frames[cuff].placement.translation,
                               ref.frames[cuff].placement.translation * h / 1.75, rtol=1e-12)
    # the reference model itself is unchanged and the unscaled copy equals it
    same = scale_model(ref, 1.75, 75.0)
    q = np.linspace(-0.3, 0.4, 7)
    np.testing.assert_allclose(pin.crba(same, same.createData(), q), pin.crba(ref, ref.createData(), q),
                               rtol=1e-12)
    # positive control: the scaled user is heavier about the hip axis by about m H² / (m0 H0²)
    M_big = pin.crba(model, model.createData(), np.zeros(7))
    M_ref = pin.crba(ref, ref.createData(), np.zeros(7))
    assert M_big[0, 0] / M_ref[0, 0] == pytest.approx(96.0 / 75.0 * (1.92 / 1.75) ** 2, rel=1e-9)


def test_stride_period_and_cuffs_follow_froude_and_lever_arm():
    assert stride_period(1.75, 1.1) == pytest.approx(1.1)
    assert stride_period(1.55, 1.1) == pytest.approx(1.1 * math.sqrt(1.55 / 1.75))
    assert stride_period(1.95, 1.1) > 1.1 > stride_period(1.50, 1.1)
    assert cuff_scale(1.75) == 1.0
    assert cuff_scale(1.9) == pytest.approx((1.9 / 1.75) ** 2)


@pytest.mark.parametrize("table, key", [
    ({"height": 2.6, "mass": 80}, "u.height"),
    ({"height": 1.8, "mass": "heavy"}, "u.mass"),
    ({"height": 1.5, "mass": 150}, "body-mass index"),
    ({"height": 1.8}, "u.mass: missing"),
    ({"height": 1.8, "mass": 80, "weight": 3}, "unknown key"),
])
def test_bad_users_name_the_key(table, key):
    with pytest.raises(AnthropometryError, match=key.replace(".", r"\.")):
        User.from_dict(table, "u")


def test_user_from_dict():
    u = User.from_dict({"name": "tall", "height": 1.9, "mass": 90})
    assert (u.name, u.height, u.mass, u.is_reference) == ("tall", 1.9, 90.0, False)
    assert User("ref").is_reference
    assert u.segments()["thigh"].mass == pytest.approx(9.0)
