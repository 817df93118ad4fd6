"""Reading the TOML configuration in ``configs/``: one place that knows where it lives."""

from __future__ import annotations

import tomllib
from functools import cache
from pathlib import Path
from typing import Any

from .errors import ConfigError

#: The project's ``configs/`` folder (next to the package in a source checkout).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read one TOML file, raising :class:`ConfigError` naming the file on any problem."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None


@cache
def _stages() -> dict[str, Any]:
    return read_toml(CONFIG_DIR / "stages.toml")


def stage_params(stage: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The parameters of one stage from ``configs/stages.toml``, updated by ``overrides``."""
    params = dict(_stages().get(stage, {}))
    if overrides:
        params.update(overrides.get(stage, {}) if stage in overrides else {})
    return params


def penalty_weights(path: str | Path | None = None) -> dict[str, Any]:
    """Penalty weights: ``{"discrete": [9 floats], "refine": [4 floats]}``.

    ``path`` defaults to ``configs/penalties/pinocchio2007.toml``; a file may hold either section.
    """
    default = read_toml(CONFIG_DIR / "penalties" / "pinocchio2007.toml")
    data = default if path is None else read_toml(path)
    out = {}
    for section, n in (("discrete", 9), ("refine", 4)):
        sec = data.get(section, default[section])
        w = sec.get("weights")
        if (
            not isinstance(w, list)
            or len(w) != n
            or not all(isinstance(x, int | float) and x >= 0 and x == x and x != float("inf") for x in w)
        ):
            raise ConfigError(f"{path}: [{section}] weights must be {n} finite non-negative numbers")
        out[section] = [float(x) for x in w]
    return out


def splits() -> dict[str, Any]:
    """The dev/test split of ``configs/splits.toml``."""
    return read_toml(CONFIG_DIR / "splits.toml")
