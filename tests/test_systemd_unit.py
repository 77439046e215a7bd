"""deploy/exo-rt.service: `systemd-analyze verify` accepts it without a single warning, and the
settings the service relies on are there (parsed like systemd: one key, last assignment wins)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
UNIT = DEPLOY / "exo-rt.service"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> key -> every assignment in order (systemd allows repeats)."""
    out: dict[str, dict[str, list[str]]] = {}
    section = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = out.setdefault(line[1:-1], {})
            continue
        assert section is not None, f"assignment outside a section: {raw!r}"
        key, sep, value = line.partition("=")
        assert sep, f"not an assignment: {raw!r}"
        section.setdefault(key.strip(), []).append(value.strip())
    return out


def verify(unit_text: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    # verify checks that ExecStart's binary exists: point it at one that does here
    path = tmp_path / "exo-rt.service"
    path.write_text(unit_text.replace("/opt/exo-rt/.venv/bin/exo-rt", "/bin/true"))
    return subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True,
                          timeout=60)


needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze not installed")


@needs_analyze
def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    res = verify(UNIT.read_text(), tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "", res.stderr


@needs_analyze
def test_verify_would_catch_a_broken_unit(tmp_path: Path) -> None:
    broken = UNIT.read_text().replace("WatchdogSec=2", "WatchdogSecs=2")
    res = verify(broken, tmp_path)
    assert "WatchdogSecs" in res.stderr


def one(unit: dict, section: str, key: str) -> str:
    values = unit[section].get(key)
    assert values, f"[{section}] {key}= missing"
    return values[-1]


def test_service_settings() -> None:
    u = parse_unit(UNIT.read_text())
    s = "Service"
    assert one(u, s, "Type") == "notify"
    assert one(u, s, "NotifyAccess") == "main"
    assert float(one(u, s, "WatchdogSec")) > 0
    assert one(u, s, "Restart") == "on-failure"
    assert one(u, s, "User") == "exo-rt" and one(u, s, "Group") == "exo-rt"
    assert one(u, s, "ExecStart").split()[1:] == ["run", "--config", "/etc/exo-rt/daemon.toml"]
    assert set(one(u, s, "AmbientCapabilities").split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert set(one(u, s, "CapabilityBoundingSet").split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert set(one(u, s, "RestrictAddressFamilies").split()) == {
        "AF_CAN", "AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    for key, value in (("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                       ("PrivateTmp", "yes"), ("LimitMEMLOCK", "infinity")):
        assert one(u, s, key) == value, key
    assert int(one(u, s, "LimitRTPRIO")) >= 80
    assert "/var/log/exo-rt" in one(u, s, "ReadWritePaths").split()
    assert one(u, s, "StandardError") == "journal"
    assert "PrivateNetwork" not in u[s]  # the daemon needs the host's CAN links
    assert one(u, "Install", "WantedBy") == "multi-user.target"


def test_sysusers_and_tmpfiles_match_the_unit() -> None:
    users = [line.split() for line in (DEPLOY / "exo-rt.sysusers.conf").read_text().splitlines()
             if line.strip() and not line.startswith("#")]
    assert users[0][:2] == ["u", "exo-rt"]
    dirs = {f[1]: f for f in (line.split() for line in (DEPLOY / "exo-rt.tmpfiles.conf").read_text().splitlines()
                              if line.strip() and not line.startswith("#"))}
    log_dir = dirs["/var/log/exo-rt"]
    assert log_dir[0] == "d" and log_dir[3:5] == ["exo-rt", "exo-rt"]
