"""What each config key is to a board: part of the method a submission competes on, part of the protocol
every ranked run shares, or the environment it ran in (docs/protocol.md, "Method and protocol keys").

A top-level key of the experiment config declares its role in its pydantic Field (`json_schema_extra`, so
`nerfslam schema` shows it as `x-role`); every key below it has its parent's role. This module imports
nothing of the project, so the config models and the board can both read it.
"""

from __future__ import annotations

from typing import Any, Literal

Role = Literal["method", "protocol", "environment"]
ROLE_KEY = "x-role"
# - method: what a submission competes on (F, G and their keys, the seed): any value is still ranked
METHOD: dict[str, Any] = {ROLE_KEY: "method"}
# - protocol: what every ranked run of a track shares (frames, iterations, rays, keyframes, sampling, losses,
#   truncation, meshing, poses): changing one makes a run unofficial
PROTOCOL: dict[str, Any] = {ROLE_KEY: "protocol"}
# - environment: where it ran (device, threads); boards tell machines apart by their hardware label instead
ENVIRONMENT: dict[str, Any] = {ROLE_KEY: "environment"}
DEFAULT_ROLE: Role = "protocol"  # a key that declares nothing (there should be none) is protocol
