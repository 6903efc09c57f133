"""Where shipped files are found (no ROS import): the share directory of an installed ament
package, looked up the way ament_index_python does (AMENT_PREFIX_PATH), then the source tree."""

from __future__ import annotations

import os
from pathlib import Path

#: the ament package this repository builds (package.xml, setup.py)
PACKAGE = "afsmc_pendulum"
#: the repository root, when running from the source tree
SOURCE_ROOT = Path(__file__).resolve().parent.parent
_MARKERS = Path("share") / "ament_index" / "resource_index" / "packages"


def share_directory(package: str) -> Path | None:
    """Return PREFIX/share/`package` of the first prefix in AMENT_PREFIX_PATH that registers
    `package` in its ament resource index, or None (not installed, or the variable unset)."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / _MARKERS / package).is_file():
            return Path(prefix) / "share" / package
    return None


def config_directories(subdir: str | os.PathLike) -> list[Path]:
    """Return where shipped files under `subdir` (e.g. config/scenarios) are looked up: the
    installed share dir, then the source tree."""
    installed = share_directory(PACKAGE)
    return [*([installed / subdir] if installed is not None else []), SOURCE_ROOT / subdir]


def resolve_config_file(name_or_file: str | os.PathLike, subdir: str | Path, what: str,
                        error: type[Exception]) -> Path:
    """Return the file a `what` is given as: a path, or the name of a shipped `subdir/NAME.yaml`
    (see config_directories); raise `error` naming the known ones when there is none."""
    candidate = Path(name_or_file)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        if not candidate.is_file():
            raise error(f"{what} file {candidate} does not exist")
        return candidate
    searched = config_directories(subdir)
    for directory in searched:
        path = directory / f"{name_or_file}.yaml"
        if path.is_file():
            return path
    known = sorted({p.stem for d in searched if d.is_dir() for p in d.glob("*.yaml")})
    raise error(f"no {what} named {str(name_or_file)!r}; known: {known}")
