"""Reading a YAML/JSON config file into the plain dict that engine.config validates.

Apart from engine.config so a client that only sends a config (`nerfslam submit --config`, client/rest.py)
reads it without loading the config's models, and with them torch.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from engine.errors import ConfigError


def read_config_file(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}", source="config") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML/JSON: {exc}", source="config") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of keys, got {type(data).__name__}", source="config")
    return data
