"""The package runs from anywhere: shipped data found through importlib.resources, `exo-rt config`
copies that run outside the checkout, one import direction between telemetry and dashboards, and
(slow) the built wheel installed into a fresh virtual environment, used from an empty folder."""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
import venv
from pathlib import Path

import pytest

from exo_rt.cli_config import CopyError, copy_config, referenced_files
from exo_rt.resources import config_names, data_dir, shipped_config

ROOT = Path(__file__).resolve().parents[1]
EXO_RT = [sys.executable, "-m", "exo_rt.cli"]
DAEMON_CONFIGS = ("exo7-bench-fd", "exo7-classic", "exo7-virtual", "hk4-bench")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


def test_telemetry_never_imports_dashboards_and_still_serves() -> None:
    """dashboards -> exo_rt.telemetry only; serve/foxglove reach exo-telemetry by entry point."""
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "exo_rt").rglob("*.py")
                 if any(m == "dashboards" or m.startswith("dashboards.") for m in _imports(p))]
    assert offenders == []
    assert any(m.startswith("exo_rt.telemetry") for m in _imports(ROOT / "dashboards" / "webserver.py"))
    for cmd in ("serve", "foxglove"):
        r = subprocess.run([sys.executable, "-m", "exo_rt.telemetry.cli", cmd, "--help"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and f"exo-telemetry {cmd}" in r.stdout, r.stderr


def test_no_module_reads_data_through_the_checkout() -> None:
    """Shipped data is found through exo_rt.resources / importlib.resources, never through a path
    built from a module's own location (``__file__``), which in a wheel is not the checkout.
    (``.parents`` alone is no sign: Pinocchio's ``model.parents`` is the kinematic tree.)"""
    bad = []
    for pkg in ("exo_rt", "plant_emulator", "dashboards"):
        for p in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if isinstance(node, ast.Name) and node.id == "__file__":
                    bad.append(f"{p.relative_to(ROOT)}:{node.lineno}")
    assert bad == []


def test_every_shipped_config_names_only_package_files() -> None:
    """Each shipped config's relative paths resolve inside exo_rt/data (nothing beside the checkout)."""
    data = data_dir().resolve()
    assert set(DAEMON_CONFIGS) <= set(config_names())
    for name in config_names():
        p = shipped_config(name)
        for ref in referenced_files(p):
            assert (p.parent / ref).resolve().is_relative_to(data), (name, ref)
        text = p.read_text()
        assert "shared/" not in text.replace("# ", ""), name


def test_config_list_and_show() -> None:
    r = subprocess.run([*EXO_RT, "config", "list"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    listed = [line.split()[0] for line in r.stdout.splitlines()]
    assert listed == config_names()
    r = subprocess.run([*EXO_RT, "config", "show", "exo7-virtual"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == shipped_config("exo7-virtual").read_text()
    r = subprocess.run([*EXO_RT, "config", "show", "exo9"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no shipped config 'exo9'" in r.stderr and "exo7-virtual" in r.stderr


@pytest.mark.parametrize("name", DAEMON_CONFIGS)
def test_copied_daemon_config_is_self_contained(tmp_path: Path, name: str) -> None:
    """The copy and its DBC + signal map land in one folder, paths rewritten to the copies, comments
    kept; the copy loads, and an edit of the copied DBC is what the copy reads."""
    from exo_rt.loop.config import ConfigError, load_config

    done = copy_config(name, tmp_path)
    cfg = tmp_path / f"{name}.toml"
    assert done[0].dst == cfg and all(c.dst.parent == tmp_path for c in done)
    smap = tomllib.loads(cfg.read_text())["can"]["map"]  # the signal map, which names its DBCs
    assert "/" not in smap and (tmp_path / smap).is_file()
    dbcs = tomllib.loads((tmp_path / smap).read_text())["dbc"]
    assert dbcs and all("/" not in d and (tmp_path / d).is_file() for d in dbcs)
    for d in dbcs:
        assert (tmp_path / d).read_bytes() == (data_dir() / "dbc" / d).read_bytes()
    assert cfg.read_text().count("\n") == shipped_config(name).read_text().count("\n")
    assert load_config(cfg).buses
    (tmp_path / dbcs[0]).write_text('VERSION ""\nBO_ oops\n')
    with pytest.raises(ConfigError, match=str(tmp_path / dbcs[0])):
        load_config(cfg)


def test_config_copy_then_check_from_an_empty_folder(tmp_path: Path) -> None:
    """What a user types: `exo-rt config copy NAME DEST`, then `exo-rt check --config DEST` from
    another folder (the shipped DBC is not what the copy reads: the copy's own is)."""
    lab, empty = tmp_path / "lab", tmp_path / "empty"
    lab.mkdir()
    empty.mkdir()
    r = subprocess.run([*EXO_RT, "config", "copy", "exo7-bench-fd", str(lab / "mine.toml")],
                       capture_output=True, text=True, timeout=120, cwd=empty)
    assert r.returncode == 0, r.stderr
    assert {line.split()[1] for line in r.stdout.splitlines()} == {
        str(lab / f) for f in ("mine.toml", "exo7_fd.dbc", "exo7_fd.map.toml")}
    ok = subprocess.run([*EXO_RT, "check", "--config", str(lab / "mine.toml")], capture_output=True,
                        text=True, timeout=120, cwd=empty)
    assert ok.returncode == 0 and "bus left: load 69.2%" in ok.stdout, ok.stdout + ok.stderr


def test_copy_refuses_to_overwrite_a_different_file(tmp_path: Path) -> None:
    done = copy_config("exo7-virtual", tmp_path)
    assert {c.dst.name for c in done} == {"exo7-virtual.toml", "exo7_fd.dbc", "exo7_fd.map.toml"}
    assert all(c.written for c in done)
    again = copy_config("exo7-virtual", tmp_path)  # identical files: kept, no error
    assert not any(c.written for c in again)
    (tmp_path / "exo7_fd.map.toml").write_text("# edited by the lab\n")
    with pytest.raises(CopyError, match=r"exo7_fd.map.toml: exists and differs .*--force"):
        copy_config("exo7-virtual", tmp_path / "other.toml")
    assert (tmp_path / "exo7_fd.map.toml").read_text() == "# edited by the lab\n"
    assert not (tmp_path / "other.toml").exists() or (tmp_path / "other.toml").stat().st_size > 0
    forced = copy_config("exo7-virtual", tmp_path / "other.toml", force=True)
    assert any(c.dst.name == "exo7_fd.map.toml" and c.written for c in forced)
    r = subprocess.run([*EXO_RT, "config", "copy", "exo7-virtual", str(tmp_path / "x.txt")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "x.txt: the copy must be a .toml file" in r.stderr


def test_copied_plant_config_keeps_its_layout_name(tmp_path: Path) -> None:
    """An emulator config names its bus description (``signal_map = "exo7_fd"``, a shipped map): a
    name, not a file, left as it is."""
    copy_config("plant-bench", tmp_path)
    assert tomllib.loads((tmp_path / "plant-bench.toml").read_text())["emulator"]["signal_map"] == "exo7_fd"
    from plant_emulator.config import load_config

    assert load_config(tmp_path / "plant-bench.toml") is not None


# Which tests read vendor files: the whole signal-map module, and tests named after the vendor DBCs.
VENDOR_K = "odrive or open_actuator or vendor or float32 or signalmap"


@pytest.mark.slow
@pytest.mark.untimed
def test_suite_collects_without_shared(tmp_path: Path) -> None:
    """A copy of the checkout with no ../shared beside it: the whole suite collects, and the tests
    that read vendor DBCs skip with a reason that names the missing folder (the others pass)."""
    co = tmp_path / "checkout"
    shutil.copytree(ROOT, co, ignore=shutil.ignore_patterns(".venv", ".git", "__pycache__", "out",
                                                             ".pytest_cache", "*.egg-info", "build"))
    assert not (tmp_path / "shared").exists()
    env = {**os.environ, "PYTHONPATH": str(co)}
    pytest_cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
    collect = subprocess.run([*pytest_cmd, "--collect-only", "tests"], capture_output=True, text=True,
                             timeout=300, cwd=co, env=env)
    last = collect.stdout.strip().splitlines()[-1]
    assert collect.returncode == 0 and "tests collected" in last and "error" not in last, collect.stdout[-3000:]
    r = subprocess.run([*pytest_cmd, "-rs", "-k", VENDOR_K, "tests/test_can_codec.py",
                        "tests/test_can_e2e.py", "tests/test_dbc.py", "tests/test_busload.py",
                        "tests/test_can_signalmap.py"],
                       capture_output=True, text=True, timeout=600, cwd=co, env=env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    skips = [line for line in r.stdout.splitlines() if line.startswith("SKIPPED")]
    missing = str(tmp_path / "shared" / "dbc-vendor")
    assert skips and all(missing in line for line in skips), skips
    summary = r.stdout.strip().splitlines()[-1]  # "N passed, M skipped in ...": both kinds ran
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|skipped|failed|error)", summary)}
    assert counts.get("skipped", 0) >= 10 and counts.get("passed", 0) >= 5 and set(counts) == {"passed", "skipped"}, summary


# ---- the built wheel in a fresh virtual environment ---------------------------------------------

WHEELHOUSE = Path(os.environ.get("EXO_RT_WHEELHOUSE", Path(sys.prefix) / "wheelhouse"))
BUILD_IGNORE = shutil.ignore_patterns(".venv", ".git", "__pycache__", "out", ".pytest_cache",
                                      "*.egg-info", "build", "dist")


def _kind(doc: dict) -> str:
    if "controller" in doc:
        return "daemon"
    if "emulator" in doc:
        return "plant"
    if any("rate_hz" in b for b in doc.get("bus", [])):
        return "busload"
    return "other"


class _Steps:
    """Runs each command from the empty folder with the fresh environment only, keeps its time."""

    def __init__(self, venv_dir: Path, cwd: Path) -> None:
        self.bin = venv_dir / "bin"
        self.cwd = cwd
        self.env = {k: v for k, v in os.environ.items()
                    if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "PYTHONSTARTUP")}
        self.env["PATH"] = f"{self.bin}{os.pathsep}{os.environ.get('PATH', '')}"
        # The installed sources are new to numba's cache, so the compiled path would compile its
        # kernels here first (60-130 s); compiling, caching and a corrupted cache are
        # tests/test_compiled_cache.py's. Here the generic path runs: the same shipped data.
        self.env["EXO_RT_COMPILED"] = "0"
        self.times: dict[str, float] = {}

    def __call__(self, label: str, *argv: str, timeout: float = 120, ok: int = 0) -> str:
        t0 = time.monotonic()
        r = subprocess.run([str(self.bin / argv[0]), *argv[1:]], capture_output=True, text=True,
                           timeout=timeout, cwd=self.cwd, env=self.env)
        self.times[label] = round(time.monotonic() - t0, 1)
        assert r.returncode == ok, f"{label}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
        return r.stdout


@pytest.mark.slow
@pytest.mark.netns
@pytest.mark.timeout(1800)
def test_wheel_in_a_fresh_venv_runs_from_an_empty_folder(tmp_path: Path) -> None:
    """`pip install` of the built wheel (not editable) into a new virtual environment, from the
    wheel files scripts/bootstrap keeps (offline), then from an empty folder: exo-rt config
    list/copy, check of every shipped daemon config, every shipped emulator and bus-load config,
    sim, paper (every scenario, 0.5 s each), and a 10 s bench that succeeds, on the generic path
    (the compiled kernels are shipped; compiling them is tests/test_compiled_cache.py's)."""
    if not any(WHEELHOUSE.glob("*.whl")):
        pytest.fail(f"no wheel files in {WHEELHOUSE}: run scripts/bootstrap (it keeps them there)")
    t_start = time.monotonic()
    src, dist, venv_dir, empty = (tmp_path / n for n in ("src", "dist", "venv", "empty"))
    shutil.copytree(ROOT, src, ignore=BUILD_IGNORE)
    empty.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    offline = ["--no-index", "--find-links", str(WHEELHOUSE)]
    t0 = time.monotonic()
    b = subprocess.run([*pip, "wheel", "-q", "--no-deps", *offline, "-w", str(dist), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert b.returncode == 0, b.stderr[-3000:]
    (wheel,) = dist.glob("exo_rt-*.whl")
    t_build = time.monotonic() - t0
    t0 = time.monotonic()
    venv.EnvBuilder(with_pip=False, system_site_packages=False).create(venv_dir)
    py = venv_dir / "bin" / "python"
    i = subprocess.run([*pip, "--python", str(py), "install", "-q", "--no-compile", *offline, str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert i.returncode == 0, i.stderr[-3000:]
    t_install = time.monotonic() - t0
    shutil.rmtree(src)  # nothing may come from the copied checkout any more

    run = _Steps(venv_dir, empty)
    where = run("import", "python", "-c", "import exo_rt, plant_emulator, dashboards, sys; "
                "print(exo_rt.__file__, plant_emulator.__file__, dashboards.__file__, sys.prefix)")
    assert all(Path(p).is_relative_to(venv_dir) for p in where.split()), where
    assert not Path(where.split()[0]).is_relative_to(ROOT)
    names = [line.split()[0] for line in run("config list", "exo-rt", "config", "list").splitlines()]
    assert names == config_names(), names
    run("dashboards data", "python", "-c", "from dashboards.webserver import WEB_DIR, plotly_js; "
        "from dashboards.foxglove_layout import SHIPPED; "
        "assert (WEB_DIR / 'index.html').is_file() and SHIPPED.is_file() and plotly_js().is_file()")
    assert "exo-telemetry serve" in run("telemetry serve", "exo-telemetry", "serve", "--help")
    shipped = run("kernels shipped", "python", "-c", "import importlib.util as u; "
                  "from exo_rt.control.compiled import _KERNEL_MODULES as m, enabled; "
                  "print(enabled(), len(m), *(u.find_spec(k).origin for k in m))").split()
    assert shipped[0] == "False" and len(shipped) == 2 + int(shipped[1]) >= 6, shipped  # =0 honoured
    assert all(Path(p).is_relative_to(venv_dir) and Path(p).is_file() for p in shipped[2:]), shipped

    kinds: dict[str, list[str]] = {}
    for n in names:
        kinds.setdefault(_kind(tomllib.loads(shipped_config(n).read_text())), []).append(n)
    assert set(DAEMON_CONFIGS) <= set(kinds["daemon"]) and kinds["plant"] and kinds["busload"]
    for n in kinds["daemon"]:
        assert "ok (" in run(f"check {n}", "exo-rt", "check", "--config", n)
    for n in kinds["plant"]:
        run(f"plant {n}", "python", "-c", f"from plant_emulator.config import load_config; load_config({n!r})")
    for n in kinds["busload"]:
        assert "load" in run(f"busload {n}", "exo-rt", "busload", "--config", n)
    run("config copy", "exo-rt", "config", "copy", "exo7-bench-fd", "mine.toml")
    assert "ok (" in run("check copy", "exo-rt", "check", "--config", "mine.toml")

    run("sim", "exo-rt", "sim", "--scenario", "exo7-adaptive", "--law", "ls_safeguarded",
        "--seconds", "1", "--out", "sim", "--quiet", timeout=600)
    metrics = json.loads(next((empty / "sim").rglob("metrics.json")).read_text())
    assert metrics
    run("paper", "exo-rt", "paper", "--seconds", "0.5", "--out", "paper", "--quiet", timeout=900)
    assert (empty / "paper" / "summary.md").is_file()
    run("bench", "exo-rt", "bench", "--seconds", "10", "--lockstep", "--out", "bench", timeout=600)
    rep = json.loads((empty / "bench" / "report.json").read_text())
    assert rep["success"] is True and rep["success_problems"] == [], rep["success_problems"]
    assert rep["seconds"]["requested"] == 10.0
    times = {"build_wheel": round(t_build, 1), "install": round(t_install, 1), **run.times,
             "total": round(time.monotonic() - t_start, 1)}
    print("install test times (s):", json.dumps(times))
