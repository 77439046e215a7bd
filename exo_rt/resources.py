"""Shipped data of the package, found through ``importlib.resources`` so a plain ``pip install``
works from any directory: configs, the reference bus (DBC files and signal maps), robots.

Layout inside the installed package::

    exo_rt/data/configs/<name>.toml    daemon, emulator, bus-load and sweep configs
    exo_rt/data/dbc/<file>             DBC files and their signal maps (*.map.toml)
    exo_rt/data/robots/<name>/         robot descriptions (robot.toml + URDF)

Shipped configs refer to their DBCs by relative path (``../dbc/exo7_fd.dbc``), so a copy made
with ``exo-rt config copy`` next to its own DBC files, or the shipped file itself, both resolve.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["ResourceError", "config_names", "data_dir", "dbc_dir", "resolve_config", "shipped_config"]


class ResourceError(ValueError):
    """A name that is neither an existing file nor a shipped resource (lists what is shipped)."""


def data_dir() -> Path:
    """The package's data folder (a real directory: the package is installed unzipped)."""
    return Path(str(resources.files("exo_rt") / "data"))


def dbc_dir() -> Path:
    return data_dir() / "dbc"


def _configs_dir() -> Path:
    return data_dir() / "configs"


def config_names() -> list[str]:
    """Names of the shipped configs (file stems), sorted."""
    return sorted(p.stem for p in _configs_dir().glob("*.toml"))


def shipped_config(name: str) -> Path:
    """The shipped config ``name`` (``exo7-bench-fd`` or ``exo7-bench-fd.toml``)."""
    stem = name[:-5] if name.endswith(".toml") else name
    p = _configs_dir() / f"{stem}.toml"
    if not p.is_file():
        raise ResourceError(f"no shipped config {name!r}; shipped: {', '.join(config_names())}")
    return p


def resolve_config(arg: str | Path) -> Path:
    """A config argument as the user gave it: an existing file path wins, else a shipped name.

    A path-looking argument (with a separator) that does not exist is an error naming the path,
    never silently replaced by a shipped file of the same name."""
    p = Path(arg)
    if p.is_file():
        return p
    s = str(arg)
    if "/" in s or s.startswith("."):
        raise ResourceError(f"{s}: config file not found (shipped configs: {', '.join(config_names())})")
    try:
        return shipped_config(s)
    except ResourceError:
        raise ResourceError(f"{s}: neither a config file nor a shipped config; shipped: "
                            f"{', '.join(config_names())}") from None
