"""The UPO catalog: periodic orbits with the model they belong to, as YAML (no ROS import).

    format: afsmc_pendulum/upo_catalog/1
    model:
      parameters: {a: 0.16, b: 0.06, ..., omega: 5.61}   # every parameter of Eq. (1) [SI]
      section_phase: 0.0           # forcing phase theta0 of the section [rad]
      steps_per_period: 1120       # RK4 steps per forcing period
      integration_step: 0.0010001  # dt = T / steps_per_period [s]
      forcing_period: 1.12         # T = 2 pi / omega [s]
    orbits:
      - id: P1a
        period: 1                  # forcing periods per revolution
        duration: 1.12             # p T [s]
        section_point: [3.36, -1.14]          # [phi rad, phi_dot rad/s] at the section
        floquet_multipliers: [-0.26, -3.16]   # real, or [re, im] pairs
        stable: false
        residual: 2.8e-14          # |P^p(x*) - x*| of the RK4 map
        crossings: 2               # phi_dot = 0 crossings per revolution
        sample_interval: 0.01      # [s]
        samples: {phi: [...], phi_dot: [...], phi_ddot: [...]}   # one revolution from the section

Floats are written with 17 significant digits, so a catalog read back is the catalog written.
A catalog belongs to one model: `check_model` refuses other parameters, naming what differs.
Shipped catalogs are found by name in config/ (installed share directory first, then the
source tree), the way scenarios are.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from afsmc_common.paths import resolve_config_file
from pendulum_sim.model import PendulumParameters

from .orbit import PeriodicOrbit
from .section import StroboscopicSection

FORMAT = "afsmc_pendulum/upo_catalog/1"
CATALOG_DIR = Path("config")
DEFAULT_CATALOG = "upo_catalog"

_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_SafeDumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class CatalogError(ValueError):
    """A catalog that cannot be found, read or used; the message says which and why."""


class CatalogModelMismatch(CatalogError):
    """A catalog computed for other model parameters than the ones it is used with."""


def _complex_entry(value: complex) -> float | list[float]:
    return float(value.real) if value.imag == 0.0 else [float(value.real), float(value.imag)]


def _parse_multiplier(value: Any, where: str) -> complex:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return complex(float(value), 0.0)
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return complex(float(value[0]), float(value[1]))
    raise CatalogError(f"{where}: a Floquet multiplier must be a number or [re, im], got {value!r}")


@dataclass(frozen=True)
class UpoCatalog:
    """Orbits of one model's section map; `source` is the file it was read from, if any."""

    section: StroboscopicSection
    orbits: tuple[PeriodicOrbit, ...]
    source: str = ""

    def __post_init__(self) -> None:
        ids = [o.id for o in self.orbits]
        duplicated = sorted({i for i in ids if ids.count(i) > 1})
        if duplicated:
            raise CatalogError(f"orbit ids must be unique, repeated: {duplicated}")
        object.__setattr__(self, "orbits", tuple(self.orbits))

    @property
    def parameters(self) -> PendulumParameters:
        return self.section.parameters

    @property
    def ids(self) -> list[str]:
        return [o.id for o in self.orbits]

    def orbit(self, orbit_id: str) -> PeriodicOrbit:
        """Return the orbit named `orbit_id` (e.g. 'P1a')."""
        for candidate in self.orbits:
            if candidate.id == orbit_id:
                return candidate
        raise CatalogError(f"catalog {self.source or '(in memory)'} has no orbit {orbit_id!r}; "
                           f"known: {self.ids}")

    def periods(self) -> list[int]:
        return sorted({o.period for o in self.orbits})

    def model_differences(self, parameters: PendulumParameters, rel_tol: float = 1e-12) -> list[str]:
        """Return 'name: catalog value vs given value' for every parameter that differs."""
        mine, theirs = self.parameters.as_dict(), parameters.as_dict()
        return [f"{name}: {mine[name]!r} in the catalog vs {theirs[name]!r}"
                for name in mine
                if not math.isclose(mine[name], theirs[name], rel_tol=rel_tol, abs_tol=0.0)]

    def check_model(self, parameters: PendulumParameters) -> None:
        """Raise CatalogModelMismatch unless the catalog was computed for `parameters`."""
        differences = self.model_differences(parameters)
        if differences:
            raise CatalogModelMismatch(
                f"catalog {self.source or '(in memory)'} was computed for other model parameters "
                f"({'; '.join(differences)}); its orbits are not orbits of this pendulum. Recompute "
                f"it for these parameters with upo_search, or use the model it was made for.")

    def to_mapping(self) -> dict[str, Any]:
        section = self.section
        return {
            "format": FORMAT,
            "model": {
                "parameters": {k: float(v) for k, v in section.parameters.as_dict().items()},
                "section_phase": float(section.section_phase),
                "steps_per_period": int(section.steps_per_period),
                "integration_step": float(section.step),
                "forcing_period": float(section.forcing_period),
                "integrator": "classical RK4 of Eq. (1), u = 0, p = 0 (pendulum_sim.integrator)",
            },
            "orbits": [_orbit_mapping(o) for o in self.orbits],
        }

    def write(self, path: str | os.PathLike) -> Path:
        """Write the catalog as YAML (atomically: a partial file is never left at `path`)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".partial")
        header = ("# UPO catalog of the uncontrolled chaotic pendulum (Eq. 1), written by upo_search.\n"
                  "# Orbits of the stroboscopic section map; see upo_planner/catalog.py for the fields.\n")
        tmp.write_text(header + yaml.dump(self.to_mapping(), Dumper=_SafeDumper, sort_keys=False,
                                          default_flow_style=None, width=110))
        tmp.replace(path)
        return path

    @classmethod
    def from_mapping(cls, spec: Mapping[str, Any], source: str = "") -> UpoCatalog:
        """Validate a catalog mapping (see the module docstring); every orbit is complete."""
        where = source or "catalog"
        if not isinstance(spec, Mapping):
            raise CatalogError(f"{where} must be a mapping at the top level")
        if spec.get("format") != FORMAT:
            raise CatalogError(f"{where}: format must be {FORMAT!r}, got {spec.get('format')!r}")
        try:
            model = spec["model"]
            parameters = PendulumParameters.from_mapping(model["parameters"])
            missing = sorted(set(PendulumParameters().as_dict()) - set(model["parameters"]))
            if missing:
                raise CatalogError(f"{where}: model.parameters lacks {missing} (every parameter is stated)")
            section = StroboscopicSection(parameters, float(model["section_phase"]),
                                          int(model["steps_per_period"]))
            if not math.isclose(float(model["integration_step"]), section.step, rel_tol=1e-12):
                raise CatalogError(f"{where}: integration_step {model['integration_step']} is not "
                                   f"T / steps_per_period = {section.step}")
            orbits = [_orbit_from_mapping(item, section, f"{where} orbit {i}")
                      for i, item in enumerate(spec.get("orbits") or [])]
        except CatalogError:
            raise
        except (KeyError, TypeError, ValueError) as error:
            detail = f"missing key {error}" if isinstance(error, KeyError) else str(error)
            raise CatalogError(f"{where}: {detail}") from None
        return cls(section, tuple(orbits), source)

    @classmethod
    def read(cls, path: str | os.PathLike) -> UpoCatalog:
        path = Path(path)
        try:
            spec = yaml.load(path.read_text(), Loader=_SafeLoader)
        except (OSError, yaml.YAMLError) as error:
            raise CatalogError(f"cannot read catalog {path}: {error}") from None
        return cls.from_mapping(spec, str(path))


def _orbit_mapping(orbit: PeriodicOrbit) -> dict[str, Any]:
    samples = orbit.samples
    return {
        "id": orbit.id,
        "period": int(orbit.period),
        "duration": float(orbit.duration),
        "section_point": [float(orbit.section_point[0]), float(orbit.section_point[1])],
        "floquet_multipliers": [_complex_entry(z) for z in orbit.multipliers],
        "stable": bool(orbit.stable),
        "residual": float(orbit.residual),
        "crossings": int(orbit.crossings),
        "sample_interval": float(orbit.sample_interval),
        "samples": {"phi": [float(v) for v in samples[:, 0]],
                    "phi_dot": [float(v) for v in samples[:, 1]],
                    "phi_ddot": [float(v) for v in samples[:, 2]]},
    }


def _orbit_from_mapping(item: Mapping[str, Any], section: StroboscopicSection, where: str) -> PeriodicOrbit:
    if not isinstance(item, Mapping):
        raise CatalogError(f"{where} must be a mapping")
    where = f"{where} ({item.get('id', '?')})"
    period = item["period"]
    if isinstance(period, bool) or not isinstance(period, int):
        raise CatalogError(f"{where}: period must be an integer, got {period!r}")
    samples = item["samples"]
    rows = np.column_stack([np.asarray(samples[k], dtype=float) for k in ("phi", "phi_dot", "phi_ddot")])
    orbit = PeriodicOrbit(
        id=str(item["id"]), period=period, forcing_period=section.forcing_period,
        section_point=tuple(float(v) for v in item["section_point"]),
        multipliers=tuple(_parse_multiplier(z, where) for z in item["floquet_multipliers"]),
        residual=float(item["residual"]), samples=rows, sample_interval=float(item["sample_interval"]),
        crossings=int(item.get("crossings", 0)))
    if bool(item["stable"]) != orbit.stable:
        raise CatalogError(f"{where}: stable: {item['stable']} contradicts its multipliers "
                           f"{orbit.multipliers}")
    if not np.allclose(rows[0, :2], orbit.section_point, rtol=0.0, atol=1e-12):
        raise CatalogError(f"{where}: samples do not start at the section point")
    return orbit


def resolve_catalog_path(name_or_file: str | os.PathLike = DEFAULT_CATALOG) -> Path:
    """Return the file of a catalog given as a path or as a shipped catalog's name."""
    return resolve_config_file(name_or_file, CATALOG_DIR, "catalog", CatalogError)


_CACHE: dict[tuple[str, float], UpoCatalog] = {}


def load_catalog(name_or_file: str | os.PathLike = DEFAULT_CATALOG) -> UpoCatalog:
    """Load a catalog by name (config/NAME.yaml) or by file path; repeated loads of an unchanged
    file return the same value."""
    path = resolve_catalog_path(name_or_file).resolve()
    key = (str(path), path.stat().st_mtime)
    if key not in _CACHE:
        _CACHE[key] = UpoCatalog.read(path)
    return _CACHE[key]
