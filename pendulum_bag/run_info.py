"""Run information stored in a bag's metadata records, so that a bag alone says how it was made.

Records (MCAP metadata, string -> string):

* `afsmc_pendulum`: package_version, created_by (simulate / recorder), created_at (UTC ISO 8601),
  ros_distro, and whatever else the writer knows (e.g. the scenario's name);
* any record the caller passes: name -> mapping; values that are not strings are stored as JSON.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import yaml

from afsmc_common.paths import PACKAGE

RUN_RECORD = PACKAGE


def package_version() -> str:
    """Return the package's version: the installed distribution's, else package.xml's."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version(PACKAGE)
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover
        pass
    package_xml = Path(__file__).resolve().parent.parent / "package.xml"
    try:
        match = re.search(r"<version>([^<]+)</version>", package_xml.read_text())
    except OSError:
        match = None
    return match.group(1).strip() if match else "unknown"


def as_record(values: Mapping) -> dict[str, str]:
    """Return `values` as an MCAP metadata mapping: strings kept, anything else as JSON."""
    return {str(key): value if isinstance(value, str) else json.dumps(value, sort_keys=True)
            for key, value in values.items()}


def run_record(created_by: str, **extra) -> dict[str, str]:
    """Return the `afsmc_pendulum` record: package version, creator, time, ROS distro, extra."""
    values = {
        "package_version": package_version(),
        "created_by": created_by,
        "created_at": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"),
    }
    values.update(extra)
    return as_record(values)


class MetadataFileError(ValueError):
    """A --metadata file that cannot be read or is not a mapping of records."""


def load_metadata_file(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Read a JSON or YAML file of run information as metadata records.

    The file is a mapping; each key whose value is a mapping becomes a record of that name, and
    the remaining top-level scalars go to a record `run`. E.g.

        scenario: generic_orbit
        afsmc_controller: {surface_slope: 10.0, fuzzy_enabled: true}
    """
    try:
        spec = yaml.safe_load(Path(path).read_text())  # YAML is a superset of JSON
    except (OSError, yaml.YAMLError) as error:
        raise MetadataFileError(f"cannot read metadata file {path}: {error}") from None
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise MetadataFileError(f"metadata file {path} must hold a mapping, got {type(spec).__name__}")
    records: dict[str, dict[str, str]] = {}
    scalars = {}
    for key, value in spec.items():
        if isinstance(value, Mapping):
            records[str(key)] = as_record(value)
        else:
            scalars[key] = value
    if scalars:
        records.setdefault("run", {}).update(as_record(scalars))
    return records
