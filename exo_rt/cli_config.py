"""``exo-rt config list|show|copy``: the shipped configs, and an editable copy of one.

``exo-rt config copy NAME DEST`` makes a self-contained copy: the config, and every file it
refers to by a relative path (DBC files, their signal maps ``<stem>.map.toml``, and whatever those
refer to in turn), copied into DEST's folder, with the config's path strings rewritten to the
copies' bare file names. The copy then runs from anywhere (``exo-rt run --config DEST``), keeps
working when the package is upgraded or removed, and its bus description can be edited with it.
Names (``dbc = "fd"``, ``[model] robot = "exo7"``) stay names: they resolve to the package's data.
Nothing is overwritten unless ``--force``; an identical file already there is left alone.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from exo_rt.resources import ResourceError, config_names, shipped_config


class CopyError(ValueError):
    """A copy that would overwrite a different file or cannot read what it copies."""


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    p = sub.add_parser("list", help="the shipped configs, one a line: name and what it is")
    p.add_argument("--paths", action="store_true", help="print each file's path instead")
    p = sub.add_parser("show", help="print a shipped config")
    p.add_argument("name")
    p = sub.add_parser("copy", help="copy a shipped config and the files it refers to")
    p.add_argument("name", help="a shipped config's name (exo-rt config list)")
    p.add_argument("dest", type=Path, help="new file (.toml) or an existing folder")
    p.add_argument("--force", action="store_true", help="overwrite files that differ")


def describe(path: Path) -> str:
    """The config's first comment line: what the file says it is."""
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
        if line.strip():
            break
    return ""


@dataclass(frozen=True)
class Copied:
    src: Path
    dst: Path
    written: bool  # False: an identical file was already there


def _strings(doc: Any) -> Iterator[str]:
    if isinstance(doc, str):
        yield doc
    elif isinstance(doc, dict):
        for v in doc.values():
            yield from _strings(v)
    elif isinstance(doc, list):
        for v in doc:
            yield from _strings(v)


def referenced_files(path: Path) -> list[str]:
    """The relative path strings in a TOML file that name an existing file beside it (DBCs, maps),
    in the order they first appear. Bare names that are not files (``"exo7"``, ``"fd"``) are not
    references."""
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CopyError(f"{path}: cannot read: {exc}") from None
    out: list[str] = []
    for s in _strings(doc):
        if s and not Path(s).is_absolute() and s not in out and (path.parent / s).is_file():
            out.append(s)
    return out


def _companions(src: Path) -> list[Path]:
    # A DBC's signal map sits beside it as <stem>.map.toml (exo_rt/data/dbc/README.md).
    m = src.with_name(src.stem + ".map.toml")
    return [m] if src.suffix == ".dbc" and m.is_file() else []


def _put(src: Path, dst: Path, text: bytes, force: bool) -> Copied:
    if dst.exists():
        if dst.read_bytes() == text:
            return Copied(src, dst, False)
        if not force:
            raise CopyError(f"{dst}: exists and differs from {src} (use --force to overwrite)")
    dst.write_bytes(text)
    return Copied(src, dst, True)


def copy_config(name: str, dest: Path, force: bool = False) -> list[Copied]:
    """Copy shipped config ``name`` to ``dest`` (a file, or a folder to put ``<name>.toml`` in) with
    every file it refers to, recursively, flattened into dest's folder (see the module doc)."""
    src = shipped_config(name)
    if dest.is_dir():
        dest = dest / src.name
    if dest.suffix != ".toml":
        raise CopyError(f"{dest}: the copy must be a .toml file or an existing folder")
    folder = dest.parent
    if not folder.is_dir():
        raise CopyError(f"{folder}: no such folder")
    done: list[Copied] = []
    names: dict[str, Path] = {}  # file name in the copy's folder -> the shipped file it holds

    def claim(s: Path, target_name: str) -> None:
        prev = names.setdefault(target_name, s.resolve())
        if prev != s.resolve():
            raise CopyError(f"{src}: {prev} and {s} would both be copied as {folder / target_name}")

    def copy_one(s: Path, target: Path) -> None:
        text = s.read_text() if s.suffix == ".toml" else None
        if text is None:
            done.append(_put(s, target, s.read_bytes(), force))
        else:
            for ref in referenced_files(s):
                r = (s.parent / ref).resolve()
                claim(r, r.name)
                # the quoted string as written, in either TOML string style
                text = text.replace(f'"{ref}"', f'"{r.name}"').replace(f"'{ref}'", f"'{r.name}'")
            done.append(_put(s, target, text.encode(), force))
            for ref in referenced_files(s):
                r = (s.parent / ref).resolve()
                if not any(c.src == r for c in done):
                    copy_one(r, folder / r.name)
        for c in _companions(s):
            if not any(d.src == c for d in done):
                claim(c, c.name)
                copy_one(c, folder / c.name)

    claim(src, dest.name)
    copy_one(src, dest)
    return done


def run(args: argparse.Namespace) -> int:
    try:
        if args.config_command == "list":
            for n in config_names():
                p = shipped_config(n)
                print(p if args.paths else f"{n:<22} {describe(p)}")
            return 0
        if args.config_command == "show":
            sys.stdout.write(shipped_config(args.name).read_text())
            return 0
        done = copy_config(args.name, args.dest, args.force)
    except (ResourceError, CopyError, OSError) as exc:
        print(f"exo-rt config {args.config_command}: error: {exc}", file=sys.stderr)
        return 2
    for c in done:
        print(f"{'wrote' if c.written else 'kept '} {c.dst}  (from {c.src})")
    return 0
