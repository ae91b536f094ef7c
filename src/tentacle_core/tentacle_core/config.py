"""Where the lab's configuration and message definitions are, and reading numbers out of config files.

One mechanism, for a checkout and an installed copy alike:

- ``TENTACLE_CONFIG_DIR`` names the config folder (``lab.yaml``, ``scene.yaml``, ``scenes/``, ...). Unset,
  it is the ``config/`` folder of the repository this package was installed from (editable install:
  the first folder above this file that holds ``config/lab.yaml``).
- ``TENTACLE_MSGS_DIR`` names the folder with ``tentacle_msgs``' ``.msg`` files. Unset, the installed
  share of ``tentacle_msgs`` (``<prefix>/share/tentacle_msgs/msg``, which colcon writes into ``.venv``)
  is used, then the repository's ``src/tentacle_msgs/msg``.
- ``TENTACLE_DATA_DIR`` names where caches and run outputs go (default: the repository root, so
  ``cache/`` and ``runs/`` sit beside ``config/``).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any


class ConfigLocationError(RuntimeError):
    """The config folder or the message definitions cannot be found; the message says what to set."""


def _repository_root() -> Path | None:
    for folder in Path(__file__).resolve().parents:
        if (folder / "config" / "lab.yaml").is_file():
            return folder
    return None


def _config_dir() -> Path:
    explicit = os.environ.get("TENTACLE_CONFIG_DIR")
    if explicit:
        return Path(explicit).expanduser().resolve()
    root = _repository_root()
    if root is None:
        raise ConfigLocationError("cannot find the lab's config folder: set TENTACLE_CONFIG_DIR to it")
    return root / "config"


def _data_dir() -> Path:
    explicit = os.environ.get("TENTACLE_DATA_DIR")
    if explicit:
        return Path(explicit).expanduser().resolve()
    return CONFIG_DIR.parent


def message_definitions_dir() -> Path:
    """The folder holding ``tentacle_msgs``' ``.msg`` files (see the module docstring for the order)."""
    explicit = os.environ.get("TENTACLE_MSGS_DIR")
    candidates = [Path(explicit)] if explicit else []
    candidates.append(Path(sys.prefix) / "share" / "tentacle_msgs" / "msg")
    root = _repository_root()
    if root is not None:
        candidates.append(root / "src" / "tentacle_msgs" / "msg")
    for folder in candidates:
        if any(folder.glob("*.msg")):
            return folder
    raise ConfigLocationError(
        f"no tentacle_msgs .msg files in {', '.join(map(str, candidates))}: set TENTACLE_MSGS_DIR"
    )


#: the lab's config folder
CONFIG_DIR = _config_dir()
#: where ``cache/`` and ``runs/`` go
DATA_DIR = _data_dir()
CACHE_DIR = DATA_DIR / "cache"
RUNS_DIR = DATA_DIR / "runs"


def read_yaml_file(file: Path, what: str, error: type[Exception] = ValueError) -> Any:
    """The parsed YAML of ``file`` (``{}`` when empty).

    Raises:
        error: the file is unreadable or not valid YAML; the message names the file and says which
            kind of file (``what``) was expected.
    """
    import yaml

    try:
        text = file.read_text()
    except OSError as exc:
        raise error(f"{file}: cannot read {what} ({exc.strerror})") from exc
    try:
        return yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise error(f"{file}: malformed YAML ({exc})") from exc


def read_number(
    section: dict[str, Any], key: str, where: str, error: type[Exception] = ValueError, positive: bool = True
) -> float:
    """``section[key]`` as a finite float (and > 0 unless ``positive`` is False).

    Raises:
        error: the key is missing, not a number, not finite, or not positive; the message says
            ``<where>.<key>`` so a user finds the line to fix.
    """
    if key not in section:
        raise error(f"{where}: missing key '{key}'")
    try:
        value = float(section[key])
    except (TypeError, ValueError) as exc:
        raise error(f"{where}.{key}: expected a number, got {section[key]!r}") from exc
    if not math.isfinite(value):
        raise error(f"{where}.{key}: must be finite, got {value}")
    if positive and value <= 0.0:
        raise error(f"{where}.{key}: must be > 0, got {value}")
    return value
