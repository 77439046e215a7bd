"""`exo-telemetry record` in another process: SIGINT closes a complete MCAP; it decodes exactly;
`plot` draws it."""

from __future__ import annotations

import signal
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np

from exo_rt.telemetry.plot import plot_recording
from exo_rt.telemetry.publisher import TelemetryPublisher
from exo_rt.telemetry.recorder import read_arrays, read_info, read_samples
from exo_rt.telemetry.schema import dtype_for
from exo_rt.telemetry.testing import (
    StateSource, cli_command, exo7_layout, free_port, loopback_config, paced, running,
    wait_for_line,
)

N = 1500


def _run_publisher(pub: TelemetryPublisher, src: StateSource, lay) -> dict[str, list]:
    """Offer every key at its rate; return what the producer accepted, per key."""
    accepted: dict[str, list] = {"state": [], "adapt": [], "timing": [], "bus": [], "health": []}
    p_true = np.array([50.0, 1.0, 16.0, 5.12])

    def cycle(seq: int, t: float) -> None:
        src.fill(seq)
        if pub.offer_state(seq, t, src.q, src.v, src.q0, src.q_d, src.e, src.f, src.u_d, src.u_a):
            accepted["state"].append(seq)
        p_hat = p_true * (1 - np.exp(-seq / 300.0))
        if pub.offer_adapt(seq, t, p_hat, np.full(4, 1.0 / (seq + 1)), src.e, p_hat * 2, p_true):
            accepted["adapt"].append(seq)
        if pub.offer_timing(seq, t, 1e-3 + seq * 1e-9, seq * 1e-8, 2e-4, seq // 500):
            accepted["timing"].append(seq)
        if pub.offer_bus(seq, t, 0.42, seq * 22, seq * 7, 0, seq // 1000):
            accepted["bus"].append(seq)
        if pub.offer_health(seq, t, "RUNNING" if seq > 100 else "ARMED", 0):
            accepted["health"].append(seq)
        if seq in (0, 100, N - 1):
            pub.event("lifecycle", t=t, cycle=seq, note="naïve ünïcode ok", value=float(seq) / 3)

    paced(N, 1e-3, cycle)
    return accepted


def test_record_sigint_decode_exact_and_plot(tmp_path: Path) -> None:
    port = free_port()
    lay = exo7_layout()
    cfg = loopback_config(port, rates={"state": 1000, "adapt": 200, "timing": 100, "bus": 50,
                                       "health": 10})
    out = tmp_path / "run.mcap"
    src = StateSource(lay)
    with TelemetryPublisher(cfg, "exo-r", lay, info={"model": {"name": "exo7"}}) as pub:
        with running(cli_command("record", str(out), "--connect", f"tcp/127.0.0.1:{port}",
                                 "--device", "exo-r")) as rec:
            wait_for_line(rec, "ready")
            for key in ("state", "adapt", "timing", "bus", "health", "events"):
                assert pub.wait_for_subscribers(key), key
            accepted = _run_publisher(pub, src, lay)
            assert pub.flush()
            rec.send_signal(signal.SIGINT)
            assert rec.wait(timeout=30) == 0
        stats = pub.stats()

    assert out.is_file() and not (tmp_path / "run.mcap.part").exists()
    samples = read_samples(out)
    device, arrays = read_arrays(out)
    assert device == "exo-r"
    for key, seqs in accepted.items():
        assert stats[key]["dropped"] == 0
        assert arrays[key]["seq"].tolist() == seqs, key
        assert arrays[key].dtype == dtype_for(key, lay)

    st = arrays["state"]
    for row in st[::97]:
        exp = src.expected(int(row["seq"]))
        for name, values in exp.items():
            assert row[name].tolist() == values, name  # bit-exact float64 round trip
    ad = arrays["adapt"]
    p_true = np.array([50.0, 1.0, 16.0, 5.12])
    np.testing.assert_array_equal(ad["p_hat"], p_true * (1 - np.exp(-ad["seq"].astype(float)[:, None] / 300.0)))
    np.testing.assert_array_equal(ad["p_true"], np.broadcast_to(p_true, ad["p_true"].shape))
    tm = arrays["timing"]
    np.testing.assert_array_equal(tm["period"], 1e-3 + tm["seq"].astype(float) * 1e-9)
    assert arrays["health"]["state"][-1] == b"RUNNING"

    events = samples["exo/exo-r/events"]
    assert [e["cycle"] for e in events] == [0, 100, N - 1]
    assert events[0]["note"] == "naïve ünïcode ok" and events[1]["value"] == 100 / 3
    info = read_info(out)
    assert info and info[0]["model"] == {"name": "exo7"} and info[0]["layout"]["n_joints"] == 7

    pngs = plot_recording(out, tmp_path / "fig")
    assert {p.name for p in pngs} == {"tracking.png", "moments.png", "adapt.png", "timing.png"}
    for p in pngs:
        img = mpimg.imread(p)
        assert img.shape[0] > 100 and img.std() > 0.01, p  # something was drawn


def test_plot_cli_reports_missing_file(tmp_path: Path) -> None:
    import subprocess

    r = subprocess.run(cli_command("plot", str(tmp_path / "nope.mcap")), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert "nope.mcap" in r.stderr and "does not exist" in r.stderr
