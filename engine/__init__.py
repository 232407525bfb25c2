"""nerfslam-bench engine: the unified neural implicit RGB-D SLAM framework.

Library entry points: `run_sequence(config, sequence, on_progress=None, should_stop=None)`, `load_config`,
and the named configs in `presets`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from engine import presets

if TYPE_CHECKING:
    from engine.config import ExperimentConfig, load_config
    from engine.slam.loop import run_sequence

__all__ = ["ExperimentConfig", "load_config", "presets", "run_sequence"]


def __getattr__(name: str):
    # the config's models and run_sequence pull in torch; importing them on first use keeps `import engine.x`
    # light for the modules that need no engine run (the command line's parser, the service's API)
    if name in ("ExperimentConfig", "load_config"):
        from engine import config

        return getattr(config, name)
    if name == "run_sequence":
        from engine.slam.loop import run_sequence

        return run_sequence
    raise AttributeError(f"module 'engine' has no attribute {name!r}")
