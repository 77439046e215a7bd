"""Robot descriptions (exo_rt.model.description): the shipped ones, exo7 bit for bit equal to the
model the code used to build, and every refusal naming its file and key."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from exo_rt.model import (RobotDescriptionError, from_urdf, load_description, load_exo7,
                          load_robot, load_user, robot_names)
from exo_rt.model.actuators import Actuator
from exo_rt.model.description import parse_combination, robots_dir
from exo_rt.model.robot import LoadSpec

RNG = np.random.default_rng(7)


def _reference_exo7():
    """exo7 exactly as exo_rt/model/exo7.py built it before it became a description (its
    constants, copied here as the reference the description must reproduce bit for bit)."""
    joints = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
    links = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
    offsets = ((-0.10, 0.0, 0.30), (0.08, 0.0, -0.20), (0.06, 0.0, -0.20), (0.10, 0.0, -0.05),
               (0.08, 0.0, -0.20), (0.06, 0.0, -0.20), (0.10, 0.0, -0.05))
    hip_a, hip_b = (0.0739, 0.0306), (-0.0802, -0.2994)
    knee_a, knee_b = (-0.0207, 0.0773), (-0.1033, -0.2494)
    acts = [Actuator("torso_motor", "torso", "motor", 300.0, 6000.0, 300.0)]
    for side in ("l", "r"):
        acts += [Actuator(f"hip_{side}_cyl", f"hip_{side}", "cylinder", 3000.0, 60000.0, 30.0,
                          hip_a, hip_b),
                 Actuator(f"knee_{side}_cyl", f"knee_{side}", "cylinder", 3000.0, 60000.0, 30.0,
                          knee_a, knee_b),
                 Actuator(f"ankle_{side}_motor", f"ankle_{side}", "motor", 150.0, 3000.0, 300.0)]
    urdf = robots_dir() / "exo7" / "exo7.urdf"
    return from_urdf(urdf, joints, links, LoadSpec(body="torso", axis=(0.0, 0.0, 1.0)),
                     tuple(acts), p_true=(50.0, 1.0, 16.0, 5.12),
                     cuff_placements=[pin.SE3(np.eye(3), np.array(o)) for o in offsets],
                     name="exo7")


def test_shipped_robots_listed_and_load():
    names = robot_names()
    assert {"exo7", "onedof"} <= set(names)
    for name in names:
        robot = load_robot(name)
        assert robot.name == name and robot.description.name == name
        assert robot.nv == len(robot.description.joints) == len(robot.actuators)


def test_exo7_description_equals_the_coded_model_bit_for_bit():
    new, old = load_exo7(), _reference_exo7()
    assert new.joint_names == old.joint_names and new.link_names == old.link_names
    assert new.actuators == old.actuators
    assert new.cuff_frame_ids == old.cuff_frame_ids and new.cuff_components == old.cuff_components
    assert new.load_joint_id == old.load_joint_id
    for attr in ("p_true", "passive_stiffness", "passive_damping", "joint_limits"):
        assert np.array_equal(getattr(new, attr), getattr(old, attr)), attr
    assert np.array_equal(new.load.P, old.load.P)
    assert np.array_equal(new.model.armature, old.model.armature)
    for a, b in zip(new.model.inertias, old.model.inertias):
        assert np.array_equal(a.toDynamicParameters(), b.toDynamicParameters())
    for fa, fb in zip(new.model.frames, old.model.frames):
        assert fa.name == fb.name and fa.parentJoint == fb.parentJoint
        assert np.array_equal(fa.placement.homogeneous, fb.placement.homogeneous)
    dn, do = new.create_data(), old.create_data()
    for _ in range(20):
        q = RNG.uniform(new.joint_limits[:, 0], new.joint_limits[:, 1])
        v, a = RNG.normal(size=7), RNG.normal(size=7)
        p = np.array([RNG.uniform(0, 80), RNG.uniform(0, 3), RNG.uniform(-30, 30), RNG.uniform(0, 10)])
        assert np.array_equal(new.mass_matrix(dn, q, p), old.mass_matrix(do, q, p))
        assert np.array_equal(new.nonlinear(dn, q, v, p), old.nonlinear(do, q, v, p))
        assert np.array_equal(new.cuff_map(dn, q), old.cuff_map(do, q))
        Wn, Yn = new.load_regressor(dn, q, v, a)
        Wo, Yo = old.load_regressor(do, q, v, a)
        assert np.array_equal(Wn, Wo) and np.array_equal(Yn, Yo)


def test_exo7_user_model_from_the_same_description():
    user, robot = load_user("exo7"), load_exo7()
    assert user.joint_names == robot.joint_names and user.link_names == robot.link_names
    assert user.cuff_frame_ids == robot.cuff_frame_ids
    masses = [user.model.inertias[j].mass for j in range(1, 8)]
    # Winter's table for 75 kg (exo7_user.urdf, which this replaced, rounded to 3.49 and 1.09)
    np.testing.assert_allclose(masses, [50.85, 7.5, 3.4875, 1.0875, 7.5, 3.4875, 1.0875])
    np.testing.assert_allclose(user.model.inertias[1].lever, [0, 0, 0.626 * 0.288 * 1.75], atol=1e-12)
    np.testing.assert_allclose(user.model.inertias[4].lever, [0.1330, 0, 0], atol=1e-3)
    assert user.n_load_params == 0


def test_load_by_folder_and_by_toml_path(tmp_path):
    dst = tmp_path / "myexo"
    shutil.copytree(robots_dir() / "exo7", dst)
    by_folder, by_file = load_robot(dst), load_robot(dst / "robot.toml")
    assert by_folder.joint_names == by_file.joint_names == load_exo7().joint_names
    assert load_description(dst).where == str(dst / "robot.toml")


def test_parse_combination():
    np.testing.assert_array_equal(parse_combination("j_l + h_g^2 m_l"), [0, 1, 0, 1])
    np.testing.assert_array_equal(parse_combination("h_g m_l"), [0, 0, 1, 0])
    np.testing.assert_array_equal(parse_combination("m_l - 2 h_g m_l"), [1, 0, -2, 0])
    for bad in ("", "x_l", "j_l h_g m_l", "m_l - m_l"):
        with pytest.raises(ValueError):
            parse_combination(bad)


# -- refusals: each broken description names its file and key ---------------------------------------

def _broken(tmp_path: Path, edit) -> Path:
    dst = tmp_path / "x"
    shutil.copytree(robots_dir() / "exo7", dst)
    toml = dst / "robot.toml"
    text = toml.read_text()
    new = edit(text, dst)
    assert new != text, "the edit must change the description"
    toml.write_text(new)
    return dst


def _sub(old: str, new: str, count: int = 1, *more: tuple[str, str]):
    def edit(text: str, _dst: Path) -> str:
        for a, b, c in ((old, new, count), *((m[0], m[1], 1) for m in more)):
            assert a in text, a
            text = text.replace(a, b, c)
        return text
    return edit


BROKEN = [
    # (name, edit, key expected in the message, text expected in the message)
    ("actuator limit <= 0", _sub("limit = 3000.0", "limit = -5.0"), "actuators[1].limit", "> 0"),
    ("actuator rate limit missing", _sub("rate_limit = 6000.0\n", ""), "actuators[0].rate_limit", "missing"),
    ("actuator kind unknown", _sub('kind = "cylinder"', 'kind = "piston"'), "actuators[1].kind", "piston"),
    ("cylinder point missing", _sub("child_point = [-0.0802, -0.2994]\n", ""), "actuators[1].child_point", "missing"),
    ("cylinder point on the axis", _sub("parent_point = [0.0739, 0.0306]", "parent_point = [0.0, 0.0]"), "actuators[1].parent_point", "axis"),
    ("moment arm changes sign", _sub("child_point = [-0.0802, -0.2994]", "child_point = [0.0802, -0.0294]"), "actuators[1]", "moment arm"),
    ("gear ratio on a cylinder", _sub("bandwidth_hz = 30.0\n", "bandwidth_hz = 30.0\ngear_ratio = 2.0\n"), "actuators[1].gear_ratio", "only motors"),
    ("actuators out of joint order", _sub('joint = "hip_l"', 'joint = "hip_r"'), "actuators[1].joint", "joint order"),
    ("URDF joint missing", _sub('name = "ankle_r"\ngait', 'name = "ankle_x"\ngait', 1, ('joint = "ankle_r"', 'joint = "ankle_x"')), "joints[6].name", "not a moving joint"),
    ("joint listed twice", _sub('name = "ankle_r"\ngait', 'name = "ankle_l"\ngait'), "joints", "more than once"),
    ("gait source unknown", _sub('gait = "knee"', 'gait = "elbow"'), "joints[2].gait", "elbow"),
    ("leg without side", _sub('side = "l"\nsign = 1', 'sign = 1'), "joints[2].side", "missing"),
    ("sign not +-1", _sub('sign = -1', 'sign = 2'), "joints[1].sign", "1 or -1"),
    ("cuff link unknown", _sub('link = "foot_r"', 'link = "toe_r"'), "cuffs[6].link", "toe_r"),
    ("cuff without frame", _sub("frame = [0.06, 0.0, -0.20]\n", "", 1), "cuffs[2].frame", "missing"),
    ("cuff stiffness negative", _sub("k = 400.0", "k = -400.0"), "cuffs[3].k", ">= 0"),
    ("load body fixed or unknown", _sub('body = "torso"', 'body = "world"'), "load.body", "fixed to"),
    ("load axis not unit", _sub("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 2.0]"), "load.axis", "unit"),
    ("load not physical", _sub("p_true = [50.0, 1.0, 16.0, 5.12]", "p_true = [50.0, 1.0, 16.0, 1.0]"), "load.p_true", "physical"),
    ("identified wrong", _sub('identified = ["j_l + h_g^2 m_l", "h_g m_l"]', 'identified = ["m_l", "h_g m_l"]'), "load.identified", "identify"),
    ("identified unreadable", _sub('"h_g m_l"]', '"h_g x"]'), "load.identified[1]", "cannot read"),
    ("unknown key", _sub("[load]\n", "[load]\nmass = 3\n"), "load", "unknown key"),
    ("unknown top-level table", _sub("[user]", "[wearer]"), "(top level)", "unknown key"),
    ("urdf missing", _sub('urdf = "exo7.urdf"', 'urdf = "nope.urdf"'), "robot.urdf", "not found"),
    ("user urdf missing", _sub("height_m = 1.75\n", 'height_m = 1.75\nurdf = "nobody.urdf"\n'), "user.urdf", "not found"),
    ("user urdf and segments", _sub("height_m = 1.75\n", 'height_m = 1.75\nurdf = "exo7.urdf"\n'), "user.segments", "not both"),
    ("user segment unknown", _sub('segment = "hat"', 'segment = "head"'), "user.segments[0].segment", "head"),
    ("user segment missing", _sub('[[user.segments]]\nlink = "foot_r"\nsegment = "foot"\ncom_axis = [1.0, 0.0, 0.0]\n', ''), "user.segments", "foot_r"),
    ("user too light", _sub("mass_kg = 75.0", "mass_kg = 5.0"), "user.mass", "outside"),
    ("passive wrong length", _sub("[user]", "[passive]\ndamping = [1.0, 2.0]\n\n[user]"), "passive.damping", "7 finite"),
    ("limits reversed", _sub('name = "torso"\ngait = "torso"\nsign = 1', 'name = "torso"\ngait = "torso"\nsign = 1\nlimits_deg = [10.0, -10.0]'), "joints[0].limits_deg", "lower"),
    ("not TOML", _sub("[robot]", "[robot"), "robot.toml", "not valid TOML"),
]


@pytest.mark.parametrize("name,edit,key,text", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_description_names_file_and_key(tmp_path, name, edit, key, text):
    folder = _broken(tmp_path, edit)
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(folder)
    msg = str(exc.value)
    assert msg.startswith(str(folder / "robot.toml")), msg
    assert key in msg and text in msg, msg


def test_the_unbroken_copy_loads(tmp_path):
    """Positive control for the refusals: the same copy, unedited, loads."""
    dst = tmp_path / "x"
    shutil.copytree(robots_dir() / "exo7", dst)
    assert load_robot(dst).nv == 7


def test_unknown_robot_names_the_shipped_ones():
    with pytest.raises(RobotDescriptionError, match=re.escape("shipped: ") + ".*exo7"):
        load_robot("no_such_robot")
    with pytest.raises(RobotDescriptionError, match="not found"):
        load_robot("./no/such/folder")


def test_shipped_errors_name_the_package_path():
    with pytest.raises(RobotDescriptionError, match=r"^robots/onedof/robot.toml: user: missing"):
        load_user("onedof")
