"""Where named world files come from: a path variable's directories, then the built-in ones.

Why one module: vacuum maps (``LFO_MAP_PATH``) and robot rooms (``LFO_ROOM_PATH``) are found the same way —
a name is a file stem, earlier directories win, names sort naturally (``8x8-2`` before ``8x8-10``) — so a
user adds either kind by dropping a file into a directory, and both kinds answer alike.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path


def natural_key(name: str) -> list:
    """Sort key that orders the digits in a name by value."""
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


@dataclass(frozen=True)
class Catalog:
    """Files ``*<suffix>`` in the directories of ``env_var`` (in order), then in ``builtin_dir``."""

    env_var: str
    builtin_dir: Path
    suffix: str = ".txt"

    def dirs(self) -> list[Path]:
        extra = [Path(p) for p in os.environ.get(self.env_var, "").split(os.pathsep) if p.strip()]
        return extra + [self.builtin_dir]

    def index(self) -> dict[str, Path]:
        """name -> file, earlier directories winning."""
        found: dict[str, Path] = {}
        for d in self.dirs():
            if d.is_dir():
                for f in sorted(d.glob("*" + self.suffix)):
                    found.setdefault(f.stem, f)
        return found

    def names(self) -> list[str]:
        return sorted(self.index(), key=natural_key)

    def builtin_names(self) -> list[str]:
        return sorted((f.stem for f in self.builtin_dir.glob("*" + self.suffix)), key=natural_key)

    def name_of(self, path: Path) -> str:
        """A file's name: its stem for ``*<suffix>`` files, else the whole file name."""
        return path.stem if path.suffix == self.suffix else path.name

    def looks_like_path(self, name: str) -> bool:
        return os.sep in name or "/" in name or name.endswith(self.suffix)

    def searched(self) -> str:
        """How an unknown-name error says where it looked."""
        return f" (searched {self.env_var} and the built-ins)" if os.environ.get(self.env_var) else ""


__all__ = ["Catalog", "natural_key"]
