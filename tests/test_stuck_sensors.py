"""Stuck-sensor detection (exo_rt.loop.stuck) on the real plant's sensor stream.

The measurement streams come from the project's plant (plant_emulator.physics) under the real
controller (the offline simulator's exo7-known scenario: walking with the 50 kg load, the
proposed law), sampled by its sensor model (quantised encoders, noisy IMUs and cuffs, latencies)
and quantised to the reference DBC's signal scales, as the daemon decodes them. A stream with
the user standing still comes from the emulator's ``standing`` scenario. The detector is pinned
to a brute-force statement of its rule (``expected_detection``), and every "nothing detected"
check has a positive control in the same test.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from exo_rt.can.dbcload import load_dbc
from exo_rt.loop.stuck import (StuckDetector, StuckSettings, default_channels, link_joints,
                               packed_names)

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "exo_rt" / "data" / "dbc" / "exo7_fd.dbc"
WALK_S = 4.0
STAND_S = 5.0
S = StuckSettings()  # the defaults the daemon ships with


def _scales(joints: tuple[str, ...], links: tuple[str, ...]) -> np.ndarray:
    """Per packed entry, the DBC signal's scale (what one raw count is worth on the wire)."""
    sig = {s.name: s for msg in load_dbc(DBC).messages for s in msg.signals}
    pos = load_dbc(DBC).get_message_by_name("DriveFb_knee_l")
    by = {s.name: s.scale for s in pos.signals}
    out = [by["Position"]] * len(joints) + [by["Velocity"]] * len(joints)
    out += [sig[f"Moment_{link}"].scale for link in links]
    for what in ("Angle", "Rate", "Accel"):
        out += [sig[f"{what}_{j}"].scale for j in joints]
    return np.array(out)


def _pack(meas, out: np.ndarray, scale: np.ndarray) -> np.ndarray:
    n, m = meas.q.size, meas.f.size
    out[:n], out[n:2 * n], out[2 * n:2 * n + m] = meas.q, meas.v, meas.f
    out[2 * n + m:3 * n + m], out[3 * n + m:4 * n + m], out[4 * n + m:] = meas.q0, meas.v0, meas.a0
    np.round(out / scale, out=out)  # cantools' scaling: raw = round(value / scale)
    out *= scale
    return out


def _stream(standing: bool, seconds: float, freeze_imu_at: int | None = None,
            imu_joints: tuple[int, ...] = (0, 1, 2, 3)) -> tuple[np.ndarray, object, dict[str, np.ndarray]]:
    """Packed, DBC-quantised measurements of a controlled run, one row per control period.
    ``freeze_imu_at``: from that step on, the left IMU node (``imu_joints``' user angle, rate,
    acceleration) repeats its last sample, to the controller as to the stream."""
    from exo_rt.sim import scenarios

    sc = scenarios.get("exo7-known")
    robot = sc.make_robot()
    if standing:
        from plant_emulator.config import ScenarioConfig
        from plant_emulator.physics import Plant
        from plant_emulator.scenario import plant_config

        plant = Plant(robot, plant_config(robot, ScenarioConfig(name="standing")), seed=3)
    else:
        plant = sc.make_plant(robot, 3)
    pipe = sc.make_pipeline(robot, sc.make_law("proposed", robot))
    plant.reset(0.0)
    pipe.reset()
    first = pipe.step(plant.sense())
    u = np.clip(first.u_desired, -pipe.limiter.limit, pipe.limiter.limit)
    pipe.reset(u)
    plant.actuators.reset(u)
    n, m = robot.nv, len(robot.link_names)
    steps = int(round(seconds / sc.dt))
    rows = np.zeros((steps, 5 * n + m))
    scale = _scales(robot.joint_names, robot.link_names)
    q_user = np.zeros((steps, n))
    q_true = np.zeros((steps, n))
    held = None
    for k in range(steps):
        plant.step(u, sc.dt)
        meas = plant.sense()
        if freeze_imu_at is not None and k >= freeze_imu_at:
            if held is None:
                held = [a.copy() for a in (meas.q0, meas.v0, meas.a0)] if k == 0 else held_prev
            for a, h in zip((meas.q0, meas.v0, meas.a0), held):
                a[list(imu_joints)] = h[list(imu_joints)]
        held_prev = [a.copy() for a in (meas.q0, meas.v0, meas.a0)]
        u = pipe.step(meas).u_applied
        _pack(meas, rows[k], scale)
        q_user[k] = plant.truth.q_user
        q_true[k] = plant.truth.q
    return rows, robot, {"q_user": q_user, "q": q_true}


@pytest.fixture(scope="module")
def walk():
    return _stream(False, WALK_S)


@pytest.fixture(scope="module")
def stand():
    return _stream(True, STAND_S)


def _detector(robot, settings: StuckSettings = S, present=None) -> StuckDetector:
    names = packed_names(robot.joint_names, robot.link_names)
    present = [True] * len(names) if present is None else present
    return StuckDetector(settings, default_channels(robot.joint_names, robot.link_names,
                                                    link_joints(robot), present))


def _run(det: StuckDetector, rows: np.ndarray) -> tuple[int, int]:
    """(first cycle with a stuck channel, that channel's position) or (-1, -1)."""
    for c in range(rows.shape[0]):
        i = det.update(rows[c])
        if i >= 0:
            return c, i
    return -1, -1


def _freeze(rows: np.ndarray, col: int, start: int) -> np.ndarray:
    """The sensor stops at ``start``: every later sample repeats the one before ``start``
    (the emulator's ``sensor_stuck``: data signals frozen at their last value)."""
    out = rows.copy()
    out[start:, col] = rows[start - 1, col]
    return out


def expected_detection(x: np.ndarray, r: np.ndarray, window: int, confirm: int, thr: float) -> int:
    """The rule of exo_rt.loop.stuck, stated plainly (no state, every window compared in full):
    the first cycle c at which the last ``window`` samples of x are identical and, for each of
    the ``confirm`` cycles ending at c, the reference moved >= thr across its own window."""
    def moved(j: int) -> bool:
        first = max(0, j - window + 1)
        return abs(r[j] - r[first]) >= thr

    for c in range(window - 1, len(x)):
        if not np.all(x[c - window + 1:c + 1] == x[c]):
            continue
        if c - confirm + 1 >= 0 and all(moved(j) for j in range(c - confirm + 1, c + 1)):
            return c
    return -1


def _col(robot, name: str) -> int:
    return packed_names(robot.joint_names, robot.link_names).index(name)


# ---- the pairing ------------------------------------------------------------------------------

def test_cuff_links_are_paired_with_the_joint_they_hang_from(walk) -> None:
    _, robot, _ = walk
    assert link_joints(robot) == list(range(7))  # exo7: link i is the child of joint i
    pairs = {(c.name, c.ref_name) for c in _detector(robot).channels}
    assert ("cuff moment thigh_l", "position hip_l") in pairs
    assert ("position knee_l", "user angle knee_l") in pairs
    assert ("user angle knee_l", "position knee_l") in pairs
    assert ("user angle knee_l", "cuff moment shank_l") in pairs
    assert ("user accel ankle_r", "velocity ankle_r") in pairs
    assert len(pairs) == 5 * 7 + 7 + 7


def test_channels_the_bus_does_not_carry_are_never_checked(walk) -> None:
    rows, robot, _ = walk
    names = packed_names(robot.joint_names, robot.link_names)
    # a robot without IMUs: its user-motion entries stay 0.0 forever (frozen) while the joints move
    present = [not n.startswith("user ") for n in names]
    no_imu = rows.copy()
    no_imu[:, [i for i, n in enumerate(names) if n.startswith("user ")]] = 0.0
    det = _detector(robot, present=present)
    assert {c.name.split()[0] for c in det.channels} == {"cuff"}  # positions/velocities lost their reference
    assert _run(det, no_imu) == (-1, -1)
    # positive control: with every entry declared present, those zeros are (correctly) stuck
    c, i = _run(_detector(robot), no_imu)
    assert c >= 0 and _detector(robot).channels[i].name.startswith("user ")


# ---- no false positives ------------------------------------------------------------------------

def test_walking_with_every_sensor_alive_is_never_stuck(walk) -> None:
    rows, robot, _ = walk
    assert _run(_detector(robot), rows) == (-1, -1)
    # positive control: the same stream with the knee encoder stopped 1 s in
    col = _col(robot, "position knee_l")
    c, i = _run(_detector(robot), _freeze(rows, col, 1000))
    assert c > 1000 and _detector(robot).channels[i].name == "position knee_l"


def test_standing_still_with_noisy_sensors_is_never_stuck(stand, walk) -> None:
    """At rest the quantised encoders repeat their values (frozen, legitimately) and the IMUs and
    cuffs only carry noise: the references never move by the threshold."""
    rows, robot, _ = stand
    names = packed_names(robot.joint_names, robot.link_names)
    enc = [i for i, n in enumerate(names) if n.startswith("position ")]
    runs = [max(np.diff(np.flatnonzero(np.diff(rows[:, i]) != 0), prepend=0, append=len(rows)))
            for i in enc]
    assert max(runs) >= S.window, runs  # an encoder really did freeze for a window at rest
    det = _detector(robot)
    assert _run(det, rows) == (-1, -1)
    # every encoder frozen for good while standing: still nothing moves, nothing to detect ...
    frozen = rows.copy()
    for i in enc:
        frozen[1000:, i] = rows[999, i]
    assert _run(_detector(robot), frozen) == (-1, -1)
    # ... positive control: the same freeze while walking is detected
    wrows, wrobot, _ = walk
    wf = wrows.copy()
    for i in enc:
        wf[1000:, i] = wrows[999, i]
    assert _run(_detector(wrobot), wf)[0] > 1000


def test_the_held_bench_posture_is_never_stuck(walk) -> None:
    """The bench holds the robot at the user's initial posture until the operator enables:
    every frame carries the same sample, every channel is frozen."""
    rows, robot, _ = walk
    held = np.repeat(rows[:1], 3000, axis=0)
    assert _run(_detector(robot), held) == (-1, -1)
    # positive control: the walk that follows, with the ankle IMU channel stopped at its start
    col = _col(robot, "user angle knee_l")
    tail = _freeze(np.vstack([held, rows]), col, 3000 + 200)
    c, i = _run(_detector(robot), tail)
    assert c > 3200 and _detector(robot).channels[i].name.split()[0] == "user"


def test_a_glitching_reference_is_not_motion_and_a_drifting_one_neither() -> None:
    """A frozen channel at rest, its reference constant but for (a) one sample off by 10 x the
    threshold, (b) a drift of 4 x the threshold over 10 s: neither is motion. Positive controls:
    the same displacement held for ``confirm`` samples, and reached within one window."""
    names = packed_names(("j",), ("l",))
    present = [n in ("position j", "user angle j") for n in names]
    chans = [c for c in default_channels(("j",), ("l",), [0], present) if c.name == "position j"]
    packed = np.zeros((20_000, len(names)))
    ref = names.index("user angle j")

    def run(r: np.ndarray) -> int:
        p = packed.copy()
        p[:, ref] = r
        return _run(StuckDetector(S, chans), p)[0]

    base = np.zeros(len(packed))
    glitch = base.copy()
    glitch[5000] = 10 * S.angle_rad
    assert run(glitch) == -1
    held = base.copy()
    held[5000:5000 + S.confirm] = 10 * S.angle_rad
    assert run(held) == 5000 + S.confirm - 1
    drift = np.linspace(0.0, 4 * S.angle_rad, len(packed))  # 0.2 rad in 20 s
    assert run(drift) == -1
    step = base.copy()
    step[5000:] = 1.01 * S.angle_rad
    assert run(step) == 5000 + S.confirm - 1


# ---- detection, per kind, against the rule stated plainly ------------------------------------------

@pytest.mark.parametrize("channel", ["position knee_l", "cuff moment thigh_l", "user angle knee_l",
                                     "user rate hip_r", "velocity knee_r"])
def test_stuck_channel_is_detected_as_the_rule_says(walk, channel: str) -> None:
    rows, robot, _ = walk
    det0 = _detector(robot)
    ch = next(c for c in det0.channels if c.name == channel)
    thr = S.threshold(ch.kind)
    lat = []
    for start in range(600, 3400, 350):  # across the gait cycle (~1.1 s)
        f = _freeze(rows, ch.index, start)
        c, i = _run(_detector(robot), f)
        want = expected_detection(f[:, ch.index], f[:, ch.ref], S.window, S.confirm, thr)
        assert want >= 0 and (c, _detector(robot).channels[i].name) == (want, channel), (start, c, want)
        # never early: frozen for a full window, counted from the first sample of the frozen run
        # (the last live sample, or earlier if the sensor repeated that value already)
        x = f[:, ch.index]
        run0 = start - 1
        while run0 > 0 and x[run0 - 1] == x[start - 1]:
            run0 -= 1
        assert c >= run0 + S.window - 1
        lat.append(c - (start - 1))
    # walking moves every one of these references by the threshold well within a gait cycle
    assert max(lat) < 1100, lat
    print(f"\n[stuck {channel}] detection latency, samples from the last live sample: {lat}")


def test_describe_names_the_channel_and_its_reference(walk) -> None:
    rows, robot, _ = walk
    det = _detector(robot)
    c, i = _run(det, _freeze(rows, _col(robot, "cuff moment shank_l"), 1500))
    line = det.describe(i)
    assert line.startswith("cuff moment shank_l frozen at ") and "position knee_l moved" in line, line


# ---- state and settings ----------------------------------------------------------------------------

def test_nan_never_makes_a_frozen_run(walk) -> None:
    rows, robot, _ = walk
    col = _col(robot, "position knee_l")
    nan = rows.copy()
    nan[1000:, col] = math.nan  # the range check's business (SENSOR_FAULT), not a frozen value
    assert _run(_detector(robot), nan) == (-1, -1)
    assert _run(_detector(robot), _freeze(rows, col, 1000))[0] > 0  # positive control


def test_reset_forgets_the_runs(walk) -> None:
    rows, robot, _ = walk
    col = _col(robot, "position knee_l")
    f = _freeze(rows, col, 1000)
    det = _detector(robot)
    c, i = _run(det, f)
    assert c > 0
    det.reset()
    # a reset detector starts from nothing: its next detection is the rule applied to the
    # samples after the reset alone, a full window at least
    d, _ = _run(det, f[c:])
    ch = det.channels[i]
    assert d >= S.window - 1
    assert d == expected_detection(f[c:, col], f[c:, ch.ref], S.window, S.confirm, S.angle_rad)


def test_window_zero_turns_detection_off(walk) -> None:
    rows, robot, _ = walk
    f = _freeze(rows, _col(robot, "position knee_l"), 1000)
    assert _run(_detector(robot, StuckSettings(window=0)), f) == (-1, -1)
    assert _run(_detector(robot), f)[0] > 0


@pytest.mark.parametrize("kwargs, match", [
    ({"window": 1}, "window must be 0"), ({"window": -3}, "window must be 0"),
    ({"window": 2.5}, "window must be 0"), ({"confirm": 0}, "confirm must be"),
    ({"angle_rad": 0.0}, "angle_rad must be"), ({"rate_rad_s": math.inf}, "rate_rad_s must be"),
    ({"angle_rad": True}, "angle_rad must be"), ({"moment_nm": -1.0}, "moment_nm must be"),
])
def test_settings_name_the_bad_value(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StuckSettings(**kwargs)


def test_the_compiled_kernel_is_the_numpy_rule_bit_for_bit(walk) -> None:
    """exo_rt.loop.stuck_kernel against the numpy statement: every cycle's answer and, at the
    end, every piece of state, on the walking stream with channels of each kind frozen (and one
    NaN stretch)."""
    import time

    rows, robot, _ = walk
    f = rows.copy()
    for name, start in (("position knee_l", 900), ("cuff moment thigh_r", 1700), ("user rate hip_l", 2500),
                        ("velocity ankle_r", 3100)):
        f = _freeze(f, _col(robot, name), start)
    f[2000:2100, _col(robot, "user angle torso")] = math.nan
    chans = default_channels(robot.joint_names, robot.link_names, link_joints(robot),
                             [True] * rows.shape[1])
    a, b = StuckDetector(S, chans, compiled=False), StuckDetector(S, chans, compiled=True)
    assert a._kernel is None and b._kernel is not None
    hits = 0
    ta = tb = 0.0
    for c in range(f.shape[0]):
        t0 = time.perf_counter()
        ia = a.update(f[c])
        t1 = time.perf_counter()
        ib = b.update(f[c])
        tb += time.perf_counter() - t1
        ta += t1 - t0
        assert ia == ib, c
        hits += ia >= 0
        if c == 2500:
            a.reset()
            b.reset()
    assert hits > 100  # positive: the frozen channels were found (and kept being found)
    for name in ("_x0", "_run", "_moved", "_ring", "_disp"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.describe(0) == b.describe(0)
    print(f"\n[stuck update] numpy {ta / f.shape[0] * 1e6:.1f} us, compiled {tb / f.shape[0] * 1e6:.1f} us "
          "per cycle (load-dependent; not asserted)")


def test_a_frozen_imu_the_controller_follows_is_found(walk) -> None:
    """The left IMU freezes and the controller (which follows the user's measured motion) holds
    the left leg at the frozen posture: its encoders nearly stop, the user pulls on the cuffs.
    The closed loop run on the real plant; detected by whichever pairing moves first, as the rule
    says; and, positive control of the cuff pairing, the same run without it is detected later
    or not at all."""
    rows, robot, _ = _stream(False, WALK_S, freeze_imu_at=1500)
    det = _detector(robot)
    c, i = _run(det, rows)
    assert c >= 0, "the frozen IMU was not found"
    ch = det.channels[i]
    assert ch.name.startswith("user ") and ch.name.endswith(("torso", "_l")), det.describe(i)
    want = expected_detection(rows[:, ch.index], rows[:, ch.ref], S.window, S.confirm, S.threshold(ch.kind))
    assert c == want and c >= 1500 - 1 + S.window - 1, (c, want)
    without = [x for x in det.channels if x.kind != "moment"]
    c2, _ = _run(StuckDetector(S, without), rows)
    print(f"\n[stuck frozen IMU, closed loop] found at {c - 1499} samples by {ch.name} <- {ch.ref_name}; "
          f"without the cuff pairing: {c2 - 1499 if c2 >= 0 else 'never'}")
    assert c2 < 0 or c2 >= c


# ---- in the daemon: the fault monitor and the config -------------------------------------------------

def test_the_fault_monitor_reports_a_stuck_sensor_in_its_place(walk) -> None:
    """FaultMonitor with the daemon's detector: the walking stream with the knee encoder frozen
    ends in SENSOR_STUCK at the cycle the detector says; in WAITING it says nothing but keeps
    counting (the fault shows the first cycle checks start); a range fault comes first."""
    from exo_rt.loop.config import LifecycleSettings
    from exo_rt.loop.faults import FaultMonitor
    from exo_rt.loop.hardware import HardwareHealth, Measurement
    from exo_rt.loop.lifecycle import Fault, State

    rows, robot, _ = walk
    n, m = 7, 7
    f = _freeze(rows, _col(robot, "position knee_l"), 1000)
    want, _ = _run(_detector(robot), f)
    z = np.zeros(4, dtype=np.int64)
    health = HardwareHealth((1, 2, 3, 4), np.ones(4, dtype=np.int64), z.copy(), z.copy(), z.copy(), panel=0)
    lo, hi = np.full(5 * n + m, -np.inf), np.full(5 * n + m, np.inf)

    def monitor() -> FaultMonitor:
        return FaultMonitor(LifecycleSettings(panel_required=False), 4, (lo, hi), lambda q: False, 3,
                            _detector(robot))

    def feed(mon: FaultMonitor, c: int, state: State, complete: bool = True) -> Fault:
        meas = Measurement(n, m)
        meas.complete = complete
        r = f[c]
        meas.q[:], meas.v[:], meas.f[:] = r[:n], r[n:2 * n], r[2 * n:2 * n + m]
        meas.q0[:], meas.v0[:], meas.a0[:] = r[2 * n + m:3 * n + m], r[3 * n + m:4 * n + m], r[4 * n + m:]
        mon.observe(health)
        return mon.detect(meas, health, state)

    mon = monitor()
    faults = [feed(mon, c, State.RUNNING) for c in range(want + 1)]
    assert faults[want] is Fault.SENSOR_STUCK and set(faults[:want]) == {Fault.NONE}
    assert mon.stuck_description().startswith("position knee_l frozen at ")
    mon = monitor()
    assert {feed(mon, c, State.WAITING) for c in range(want + 5)} == {Fault.NONE}
    assert feed(mon, want + 5, State.READY) is Fault.SENSOR_STUCK
    # frozen at its signal's range limit: saturated (the motion beyond the sensor's range, e.g.
    # a cuff at 200 Nm after a stall of the free-running bench), not a stuck sensor
    col = _col(robot, "position knee_l")
    lo[col] = f[999, col]
    mon = monitor()
    assert Fault.SENSOR_STUCK not in {feed(mon, c, State.RUNNING) for c in range(want + 50)}  # (above: it was)
    lo[col] = -np.inf
    lo[_col(robot, "velocity hip_r")] = 1e9  # every sample out of range: SENSOR_FAULT first
    mon = monitor()
    assert feed(mon, want, State.RUNNING) is Fault.SENSOR_FAULT
    lo[_col(robot, "velocity hip_r")] = -np.inf


def test_incomplete_cycles_are_no_samples_of_a_frozen_run(walk) -> None:
    """A cycle whose feedback did not all come holds the last values, and a stall of the nodes
    longer than the window looked like a frozen sensor (seen: the emulator stopped for 100 ms,
    sensor_stuck). Incomplete cycles are no samples: the knee encoder held for 200 cycles while
    everything else moves is no fault when those cycles were incomplete, and is SENSOR_STUCK
    (positive control) when they were complete."""
    from exo_rt.loop.config import LifecycleSettings
    from exo_rt.loop.faults import FaultMonitor
    from exo_rt.loop.hardware import HardwareHealth, Measurement
    from exo_rt.loop.lifecycle import Fault, State

    rows, robot, _ = walk
    n, m = 7, 7
    col = _col(robot, "position knee_l")
    f = _freeze(rows, col, 1000)
    f[1200:, col] = rows[1200:, col]  # live again after the stall
    z = np.zeros(4, dtype=np.int64)
    health = HardwareHealth((1, 2, 3, 4), np.ones(4, dtype=np.int64), z.copy(), z.copy(), z.copy(), panel=0)
    lo, hi = np.full(5 * n + m, -np.inf), np.full(5 * n + m, np.inf)

    def run(stall_complete: bool) -> set:
        mon = FaultMonitor(LifecycleSettings(panel_required=False), 4, (lo, hi), lambda q: False, 3,
                           _detector(robot))
        out = set()
        for c in range(1400):
            r = f[c]
            meas = Measurement(n, m)
            meas.complete = stall_complete or not 1000 <= c < 1200
            meas.q[:], meas.v[:], meas.f[:] = r[:n], r[n:2 * n], r[2 * n:2 * n + m]
            meas.q0[:], meas.v0[:], meas.a0[:] = r[2 * n + m:3 * n + m], r[3 * n + m:4 * n + m], r[4 * n + m:]
            mon.observe(health)
            out.add(mon.detect(meas, health, State.RUNNING))
        return out

    assert run(stall_complete=False) == {Fault.NONE}
    assert Fault.SENSOR_STUCK in run(stall_complete=True)


@pytest.mark.parametrize("line, match", [
    ("stuck_window_cycles = 1", "lifecycle.stuck_window_cycles: must be 0 \\(off\\) or >= 2"),
    ("stuck_confirm_cycles = 0", "lifecycle.stuck_confirm_cycles"),
    ("stuck_angle_rad = 0.0", "lifecycle.stuck_angle_rad: must be > 0"),
    ("stuck_moment_nm = -3", "lifecycle.stuck_moment_nm: must be > 0"),
])
def test_stuck_settings_in_the_config_name_file_and_key(tmp_path: Path, line: str, match: str) -> None:
    from exo_rt.loop.config import ConfigError, load_config

    src = ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml"
    text = src.read_text().replace("[lifecycle]\n", f"[lifecycle]\n{line}\n")
    text = text.replace('"../', f'"{src.parent.parent}/')  # the DBC and map beside the shipped file
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        load_config(cfg)
    assert str(cfg) in str(err.value)
    ok = load_config(src).lifecycle.stuck()
    assert ok == StuckSettings()  # positive control: the shipped config gives the defaults
