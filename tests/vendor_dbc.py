"""The vendor DBC files beside the checkout (``../shared/dbc-vendor``): tests that read them skip,
naming the missing folder, when the checkout has no ``../shared`` (a clone on its own)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest

VENDOR_DIR = Path(__file__).resolve().parents[2] / "shared" / "dbc-vendor"


def missing_reason(name: str = "") -> str | None:
    """Why a vendor file cannot be read (None: it can)."""
    path = VENDOR_DIR / name if name else VENDOR_DIR
    if not VENDOR_DIR.is_dir():
        return f"vendor DBC folder {VENDOR_DIR} is missing (../shared/dbc-vendor beside the checkout)"
    if not path.exists():
        return f"vendor DBC {path} is missing from {VENDOR_DIR}"
    return None


def vendor_path(name: str) -> Path:
    """Path of vendor file ``name``; skips the calling test when it is not there."""
    why = missing_reason(name)
    if why:
        pytest.skip(why)
    return VENDOR_DIR / name


def needs_vendor(name: str = "") -> pytest.MarkDecorator:
    """``skipif`` mark for a test or a parameter that reads vendor file ``name``."""
    why = missing_reason(name)
    return pytest.mark.skipif(why is not None, reason=why or "")


@cache
def load_vendor(name: str):  # -> cantools Database
    from exo_rt.can.dbcload import load_dbc

    return load_dbc(vendor_path(name))
