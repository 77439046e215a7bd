"""The package installs, its console script routes, and its real dependencies import."""

import subprocess
import sys


def test_console_script_lists_commands() -> None:
    out = subprocess.run([sys.executable, "-m", "exo_rt.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "exo-rt" in out.stdout


def test_stack_imports() -> None:
    import can
    import cantools
    import pinocchio as pin
    import zenoh

    assert pin.Model().nq == 0
    assert hasattr(can, "Bus") and hasattr(cantools, "database") and hasattr(zenoh, "open")
