"""Replay finds the daemon's frames by their ids (issue 14 item 7), not by the direction flag.

A recording made by anyone but the daemon (the bench's CAN tap, a lab's logger) marks every frame
received; the daemon's own marks its frames sent. Both must split into the same cycles. The
frames here are the reference bus's own (SYNC, feedback, commands, the state frame, a panel
frame), written with python-can's BLF writer as a recorder would write them.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from exo_rt.loop.config import load_config
from exo_rt.loop.replay import ReplayError, daemon_tx_ids, load_cycles

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "exo_rt" / "data" / "configs" / "exo7-bench-fd.toml"


@pytest.fixture(scope="module")
def desc():
    return load_config(CFG).bus


def _ids(desc) -> dict[str, int]:
    return {r["name"]: r["id"] for r in desc.protections(0)}


def test_the_daemons_ids_come_from_the_bus_description(desc) -> None:
    tx = daemon_tx_ids(desc)
    ids = _ids(desc)
    assert {ids["SYNC"], ids["CtrlState"]} <= tx
    assert {ids[f"DriveCmd_{j}"] for j in ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")} <= tx
    # what the daemon reads is never its own
    assert not ({ids["Panel"], ids["DriveFb_knee_l"], ids["CuffL"], ids["MotionL"]} & tx)


def _session(desc, cycles: int) -> list[tuple[can.Message, bool]]:
    """A recorded session as (frame, sent by the daemon): per cycle SYNC, the drive's and the
    cuff's answers, the command, every 10th cycle CtrlState and a panel frame."""
    ids = _ids(desc)
    out = []
    t = 100.0

    def m(name: str, data: bytes) -> can.Message:
        nonlocal t
        t += 1e-5
        return can.Message(timestamp=t, arbitration_id=ids[name], is_extended_id=False, data=data, is_fd=True,
                           channel="left")

    for k in range(cycles):
        out.append((m("SYNC", bytes([0, k & 0xFF, k >> 8])), True))
        out.append((m("DriveFb_knee_l", bytes(12)), False))
        out.append((m("CuffL", bytes(12)), False))
        out.append((m("DriveCmd_knee_l", bytes(5)), True))
        if k % 10 == 0:
            out.append((m("CtrlState", bytes(4)), True))
            out.append((m("Panel", bytes(3)), False))  # read after the commands: the next cycle's
    return out


def _write(path: Path, frames: list[tuple[can.Message, bool]], as_tap: bool) -> Path:
    with can.BLFWriter(str(path)) as w:
        for msg, sent in frames:
            msg.is_rx = True if as_tap else not sent
            w.on_message_received(msg)
    return path


def _shape(cycles: dict) -> dict:
    return {k: {b: ([f.arbitration_id for f in cf.early], [f.arbitration_id for f in cf.rx],
                    [f.arbitration_id for f in cf.tx]) for b, cf in per.items()} for k, per in cycles.items()}


def test_a_tap_log_splits_into_the_same_cycles_as_the_daemons_own(desc, tmp_path: Path) -> None:
    frames = _session(desc, 25)
    own = _write(tmp_path / "run-left.blf", frames, as_tap=False)
    tap = _write(tmp_path / "bus-left.blf", frames, as_tap=True)
    sync = _sync_message(desc)
    tx = daemon_tx_ids(desc)
    a = load_cycles({"left": own}, sync, tx_ids=tx)
    b = load_cycles({"left": tap}, sync, tx_ids=tx)
    assert list(a) == list(range(25)) and _shape(a) == _shape(b)
    ids = _ids(desc)
    assert _shape(b)[3]["left"] == ([], [ids["DriveFb_knee_l"], ids["CuffL"]], [ids["SYNC"], ids["DriveCmd_knee_l"]])
    assert _shape(b)[1]["left"][0] == [ids["Panel"]]  # after cycle 0's commands: read before SYNC 1
    # positive control: by SYNC alone, the tap's commands would be taken for frames the daemon read
    c = load_cycles({"left": tap}, sync)
    assert _shape(c)[3]["left"][2] == [ids["SYNC"]] and ids["DriveCmd_knee_l"] in _shape(c)[4]["left"][0]


def test_a_log_without_the_daemons_sync_is_refused(desc, tmp_path: Path) -> None:
    frames = [(msg, sent) for msg, sent in _session(desc, 5) if not sent]
    tap = _write(tmp_path / "bus-left.blf", frames, as_tap=True)
    with pytest.raises(ReplayError, match="no SYNC frame sent by the daemon"):
        load_cycles({"left": tap}, _sync_message(desc), tx_ids=daemon_tx_ids(desc))


def _sync_message(desc):
    return desc.sync.message


def test_a_tap_shows_frames_before_the_loop_read_them_and_regroup_puts_them_back(desc, tmp_path: Path) -> None:
    """On the bus a frame can come after the cycle's last per-cycle frame and before the
    daemon's commands: the loop had stopped reading (complete) and was computing, it read that
    frame in the next cycle. Likewise after the collection deadline of a cycle that never
    completed. regroup_as_read moves such frames to the next cycle, by the recorder's stamps."""
    from exo_rt.loop.replay import regroup_as_read

    ids = _ids(desc)
    period = 1e-3
    frames = []
    for k in range(6):
        t0 = 100.0 + k * period
        frames.append((can.Message(timestamp=t0, arbitration_id=ids["SYNC"], data=bytes([0, k, 0]), is_fd=True, is_extended_id=False), True))
        if k != 4:  # cycle 4 never completes: its cuff frame is missing
            frames.append((can.Message(timestamp=t0 + 2e-4, arbitration_id=ids["DriveFb_knee_l"], data=bytes(12),
                                       is_fd=True, is_extended_id=False), False))
        frames.append((can.Message(timestamp=t0 + 3e-4, arbitration_id=ids["CuffL"], data=bytes(12), is_fd=True),
                       False))
        if k in (2, 4):  # after the cycle's last per-cycle frame (2) / after the deadline (4)
            frames.append((can.Message(timestamp=t0 + 7e-4, arbitration_id=ids["Panel"], data=bytes(3), is_fd=True),
                           False))
        frames.append((can.Message(timestamp=t0 + 8e-4, arbitration_id=ids["DriveCmd_knee_l"], data=bytes(5),
                                   is_fd=True, is_extended_id=False), True))
    tap = _write(tmp_path / "bus-left.blf", frames, as_tap=True)
    cycles = load_cycles({"left": tap}, _sync_message(desc), tx_ids=daemon_tx_ids(desc))
    assert ids["Panel"] in [m.arbitration_id for m in cycles[2]["left"].rx]  # bus order
    per_cycle = frozenset({ids["DriveFb_knee_l"], ids["CuffL"]})
    moved = regroup_as_read(cycles, per_cycle, period, 0.6 * period)
    assert moved == 2
    for k in (2, 4):
        assert ids["Panel"] not in [m.arbitration_id for m in cycles[k]["left"].rx], k
        assert [m.arbitration_id for m in cycles[k + 1]["left"].early] == [ids["Panel"]], k
    # positive control: what came in time stays where it was read
    assert [m.arbitration_id for m in cycles[3]["left"].rx] == [ids["DriveFb_knee_l"], ids["CuffL"]]
    assert [m.arbitration_id for m in cycles[4]["left"].rx] == [ids["CuffL"]]


def test_the_daemons_own_log_is_told_from_a_tap(desc, tmp_path: Path) -> None:
    from exo_rt.loop.replay import recorded_by_daemon

    frames = _session(desc, 5)
    assert recorded_by_daemon(_write(tmp_path / "run-left.blf", frames, as_tap=False), daemon_tx_ids(desc))
    assert not recorded_by_daemon(_write(tmp_path / "bus-left.blf", frames, as_tap=True), daemon_tx_ids(desc))


LATE = frozenset({*range(100, 104), *range(330, 333), 400})  # idle, running, running


@pytest.fixture(scope="module")
def scripted(tmp_path_factory: pytest.TempPathFactory):
    """tests/frame_pin.py's scripted session (virtual buses, in this process) whose nodes answer
    the LATE cycles after the daemon's collection: the daemon's own log (run-<bus>.blf), a
    separate recorder's (tap-<bus>.blf) and the daemon's --stats-json document."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    import frame_pin

    tmp = tmp_path_factory.mktemp("scripted")
    cfg = frame_pin._config(ROOT, "fd", tmp / "run.blf")
    stats: dict = {}
    frame_pin.run(ROOT, "fd", cfg=cfg, late=LATE, tap=tmp / "tap.blf", stats=stats)
    return cfg, tmp, stats, frame_pin.CYCLES


def test_late_answers_are_logged_before_the_sync_of_the_cycle_that_took_them_in(scripted) -> None:
    """The daemon takes in late answers right after it sent SYNC k (start_cycle), then cycle k's
    feedback (collect): in wire order both come after SYNC k, and replay could not tell them
    apart (CI: mismatches in the cycles after a late frame). Its own log shows the late ones
    before SYNC k, where replay feeds them to the cycle's start; the session replays bit for bit."""
    from exo_rt.loop.replay import replay

    cfg, tmp, _, n_cycles = scripted
    cycles = load_cycles({"left": tmp / "run-left.blf", "right": tmp / "run-right.blf"},
                         cfg.bus.sync.message, tx_ids=daemon_tx_ids(cfg.bus))
    fb = {r["id"] for r in cfg.bus.protections(0) if r["name"].startswith("DriveFb_")}
    for k in range(50, 500):
        early = [m.arbitration_id for cf in cycles[k].values() for m in cf.early]
        rx = [m.arbitration_id for cf in cycles[k].values() for m in cf.rx]
        if k - 1 in LATE:  # cycle k - 1's answers, read at k's start
            assert fb <= set(early), k
        else:
            assert not (fb & set(early)), k
        # positive control: a late cycle's own feedback is not read in it
        assert (fb & set(rx)) == (set() if k in LATE else fb), k
    res = replay(cfg, [tmp / "run.blf"])
    assert res.cycles == n_cycles
    assert res.mismatch_cycles == 0, [str(m) for m in res.mismatches[:3]]


def test_a_taps_log_is_placed_exactly_by_the_daemons_read_counts(scripted) -> None:
    """A separate recorder shows the frames in bus order; the daemon's read counts (its
    --stats-json bus.reads) say which cycle's start (late) or collect read each. Placed by them,
    the tap's frames are exactly where the daemon's own log has them, late answers included,
    and the tap replays bit for bit. The estimate from the recorder's stamps alone does not
    place them so (this session runs far faster than real time: its stamps say nothing)."""
    from exo_rt.loop.replay import regroup_as_read, replay, split_as_read

    cfg, tmp_path, stats, n_cycles = scripted
    reads = stats["bus"]["reads"]
    assert len(reads["cycles"]) == n_cycles and [p["bus"] for p in reads["ports"]] == ["left", "right"]
    assert sum(c[0][0] + c[1][0] for c in reads["counts"]) > 0  # late answers were read
    sync, tx = cfg.bus.sync.message, daemon_tx_ids(cfg.bus)
    per_bus = {b: tmp_path / f"{{}}-{b}.blf" for b in ("left", "right")}

    def load(stem: str) -> dict:
        return load_cycles({b: Path(str(p).format(stem)) for b, p in per_bus.items()}, sync, tx_ids=tx)

    def shape(cycles: dict) -> dict:
        return {k: {b: ([(m.arbitration_id, bytes(m.data)) for m in cf.early],
                        [(m.arbitration_id, bytes(m.data)) for m in cf.rx]) for b, cf in per.items()}
                for k, per in cycles.items()}

    from exo_rt.loop.daemon import build_robot
    from exo_rt.loop.hardware import CanHardware
    from exo_rt.loop.replay import offline_config

    hw = CanHardware(offline_config(cfg, "ids"), build_robot(cfg))
    hw.open()
    try:
        accepted = hw.accepted_ids()
    finally:
        hw.close()
    truth = shape(load("run"))
    placed = load("tap")
    assert split_as_read(placed, reads, accepted, tx)
    assert shape(placed) == truth
    estimated = load("tap")
    regroup_as_read(estimated, hw.per_cycle_ids(), 1e-3, 0.6e-3)
    assert shape(estimated) != truth  # positive control
    res = replay(cfg, [tmp_path / "tap-left.blf", tmp_path / "tap-right.blf"], reads=reads)
    assert res.split_by_reads and res.cycles == n_cycles
    assert res.mismatch_cycles == 0, [str(m) for m in res.mismatches[:3]]
