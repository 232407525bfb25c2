"""Which worker can run a submission's F and G: the plugins (engine.plugins) its config names, checked when it
is submitted and routed when it is sent (docs/extending.md, "Installing a plugin on the service").

The built-in F and G are every worker's; a plugin from another package is a worker's when its heartbeat
reports it (worker/presence.py). A submission may name only a plugin some worker has reported
(models.WorkerPlugin), and its sequences go to the queues of workers that have it (server.queues.plugin_queue).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models
from server.configs import ConfigInvalid

if TYPE_CHECKING:
    from engine.config import ExperimentConfig

# the box a plugin is built over at submission when its scenario publishes none (engine.budget sizes it on a
# real box where there is one): enough to call its builder once
_UNIT_BOX = [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]


def needed(config: dict[str, Any]) -> list[str]:
    """The plugin keys (field:kplanes, renderer:occupancy) of the plugins from other packages a resolved config
    names, sorted."""
    from engine.plugins import used_by

    return sorted(used_by(config))


def _entry(group: str, message: str) -> dict[str, Any]:
    field = f"config.{group}.type"
    return {"loc": ["body", *field.split(".")], "field": field, "msg": message, "type": "plugin"}


def check_reported(session: Session, config: dict[str, Any]) -> None:
    """422 when the config names a plugin no worker has ever reported: no run of it could start."""
    keys = needed(config)
    if not keys:
        return
    reported = set(session.scalars(select(models.WorkerPlugin.key).where(models.WorkerPlugin.key.in_(keys))))
    missing = [key for key in keys if key not in reported]
    if missing:
        raise ConfigInvalid(
            [
                _entry(
                    key.partition(":")[0],
                    f"no worker has reported plugin {key}: it is installed on this server but on no worker; "
                    "install it on a worker (docs/extending.md) or choose a built-in type",
                )
                for key in missing
            ]
        )


def check_builds(experiment: ExperimentConfig) -> None:
    """422 when a plugin's builder raises on this config: build its F and G on the meta device (nothing is
    allocated) over the config's box, or a unit box."""
    if not needed(experiment.model_dump(mode="json")):
        return
    import numpy as np
    import torch

    from engine.config import ImplicitExperiment
    from engine.fields import build_field
    from engine.plugins import PluginError
    from engine.render import build_renderer

    try:
        with torch.device("meta"):
            if isinstance(experiment, ImplicitExperiment):
                build_field(experiment.field, np.asarray(experiment.bound or _UNIT_BOX, dtype=np.float64))
            build_renderer(experiment.renderer)
    except PluginError as exc:
        raise ConfigInvalid([_entry(exc.group, str(exc))]) from None


def waiting_for_plugins(live: list[models.WorkerHeartbeat], keys: list[str], kind: str | None) -> str | None:
    """What a run needing the plugins `keys` waits for when none of the `live` workers (of its kind, that read
    its dataset) has them all; None when one has."""
    if not keys or any(set(keys) <= set(worker.plugins or {}) for worker in live):
        return None
    plural = "s" if len(keys) > 1 else ""
    return f"waiting for a {kind + ' ' if kind else ''}worker with plugin{plural} {', '.join(keys)}"
