"""Every frame the daemon sends, pinned: the scripted session of tests/frame_pin.py (enable,
e-stop, reset, a drive fault, a bad CRC, disable; CAN FD and classic exo7 buses) must produce the
transcript that the daemon of commit 6a7387e produced (tests/data/daemon_frames_exo7_*.txt.gz,
made with ``PYTHONPATH=<that checkout> python tests/frame_pin.py LAYOUT OUT <that checkout>``)
up to the cycle of the bad CRC, and from there on the transcript of the daemon with the
late/incomplete-feedback policy (exo_rt.loop.feedback: the drive's position predicted, the
adaptation not stepped on the incomplete cycle; ``*_policy.txt.gz``, made the same way).
A changed gain shows that the comparison can fail."""

from __future__ import annotations

import gzip
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import frame_pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _golden(layout: str, suffix: str = "_policy") -> list[str]:
    with gzip.open(ROOT / "tests" / "data" / f"daemon_frames_exo7_{layout}{suffix}.txt.gz", "rt") as fh:
        return fh.read().splitlines()


def _first_difference(a: list[str], b: list[str]) -> str:
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"line {i}: expected {x!r}, got {y!r}"
    return f"lengths {len(a)} vs {len(b)}"


@pytest.mark.parametrize("layout", ["fd", "classic"])
def test_the_daemon_sends_the_pinned_frames(layout: str) -> None:
    got = frame_pin.run(ROOT, layout)
    want = _golden(layout)
    kinds = [ln.split(" ", 2)[2] for ln in got if ln.startswith("transition")]
    assert "ready running operator enable" in kinds and "running safe_stop fault drive_fault" in kinds
    assert got == want, _first_difference(want, got)
    # before the incomplete cycle the policy changes nothing: 6a7387e's frames, byte for byte
    old = _golden(layout, "")
    first = next(i for i, (x, y) in enumerate(zip(old, got)) if x != y)
    assert int(old[first].split()[0]) > frame_pin.BAD_CRC_CYCLE, old[first]
    assert got[:first] == old[:first] and first > 1000


def test_a_changed_gain_changes_the_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    real = frame_pin._config

    def stiffer(root: Path, layout: str, recording=None):  # the same session with Kd 100 -> 101
        import dataclasses

        cfg = real(root, layout, recording)
        imp = dict(cfg.controller.impedance, Kd=101.0)
        return dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, impedance=imp))

    monkeypatch.setattr(frame_pin, "_config", stiffer)
    got, want = frame_pin.run(ROOT, "fd"), _golden("fd")
    assert len(got) == len(want)
    differ = [i for i, (x, y) in enumerate(zip(want, got)) if x != y]
    assert differ
    cycle, _bus, fid, _data = want[differ[0]].split()
    assert int(cycle) > 40 and fid not in ("001", "002")  # a command, after the enable
