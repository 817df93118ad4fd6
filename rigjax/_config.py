"""Where the packaged configuration lives, and reading one TOML file with errors that name it.

``configs/`` at the top of the source tree is installed as the package data ``rigjax.configs``
(see ``pyproject.toml``), so a wheel, an sdist and an editable install all find it through
:mod:`importlib.resources`.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ConfigError


def config_dir() -> Path:
    """The installed ``configs`` folder (a real folder: the package is never zipped)."""
    return Path(str(resources.files("rigjax.configs")))


def packaged(*parts: str) -> Path:
    """Path of a packaged configuration file, e.g. ``packaged("skeletons", "human.toml")``."""
    return config_dir().joinpath(*parts)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read one TOML file, raising :class:`ConfigError` naming the file on any problem."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a configuration file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid TOML (not UTF-8 text)") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None


def splits() -> dict[str, Any]:
    """The dev/test split of ``configs/splits.toml``."""
    return read_toml(packaged("splits.toml"))

