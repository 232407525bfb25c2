"""nerfslam-bench engine: the unified neural implicit RGB-D SLAM framework.

Library entry points: `run_sequence(config, sequence, on_progress=None, should_stop=None)`, `load_config`,
and the named configs in `presets`.
"""

from engine import presets
from engine.config import ExperimentConfig, load_config

__all__ = ["ExperimentConfig", "load_config", "presets", "run_sequence"]


def __getattr__(name: str):
    # run_sequence pulls in torch; importing it lazily keeps `import engine.data` / the config light
    if name == "run_sequence":
        from engine.slam.loop import run_sequence

        return run_sequence
    raise AttributeError(f"module 'engine' has no attribute {name!r}")
