from pathlib import Path

import pytest

from tests.support.plugins import EXAMPLES, RAISING_PLUGIN, plugin_env, write_package


@pytest.fixture(scope="session")
def plugin_python(tmp_path_factory) -> Path:
    """A fresh venv with the two example plugins and a plugin whose builder raises, installed by pip."""
    root = tmp_path_factory.mktemp("plugins")
    raising = write_package(root / "raises", RAISING_PLUGIN)
    return plugin_env(root / "venv", [EXAMPLES / "kplanes", EXAMPLES / "occupancy", raising])
