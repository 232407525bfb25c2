"""`nerfslam paper TABLE --via URL`: a table's rows submitted to a service through its REST API
(client.rest), followed, and their per-sequence summaries collected.

One run per row config, on the scenario of the row's dataset and the row's sequences (the slugs of
engine.paper.tables, which are the scenarios' own). The engine finds this class through the
`nerfslam.paper_executors` entry-point group (pyproject.toml), so it names nothing of the service.
"""

from __future__ import annotations

import sys
import uuid
from collections.abc import Callable
from typing import Any

from engine.errors import UserError
from engine.paper.runner import Task
from client.rest import ClientError, Service, follow

POLL_S = 5.0


class ServiceExecutor:
    def __init__(self, url: str, token: str | None, poll_s: float | None = None) -> None:
        self.service = Service(url, token)
        self.poll_s = POLL_S if poll_s is None else poll_s

    def run(self, tasks: list[Task], report: Callable[[Task, dict[str, Any]], None]) -> None:
        """Submit one run per row config, wait for them all, then report every task's summary."""
        if not tasks:
            return
        try:
            self.service.check_health()
            self.service.need_token()
            groups: dict[str, list[Task]] = {}
            for task in tasks:
                groups.setdefault(task.run, []).append(task)
            batch = uuid.uuid4().hex[:12]
            submitted = []
            for i, (run, members) in enumerate(groups.items()):
                body = {
                    "method_name": f"nerfslam paper: {run}",
                    "description": "a row of a paper table (nerfslam paper)",
                    "scenario": members[0].sequence.dataset.scenario,
                    "sequences": [t.sequence.slug for t in members],
                    "config": members[0].config,
                }
                resp = self.service.json(
                    "POST", "/runs", f"submitting {run!r}", json=body, headers={"Idempotency-Key": f"paper-{batch}-{i}"}
                )
                print(f"submitted run {resp['id']}: {run} -> {self.service.base}{resp['url']}", file=sys.stderr)
                submitted.append((resp, members))
            finished = follow(self.service, [r for r, _ in submitted], self.poll_s)
            for run_view, (_, members) in zip(finished, submitted):
                results = self.service.json(
                    "GET", f"/runs/{run_view['id']}/results", f"reading the results of run {run_view['id']}"
                )
                by_slug = {r["sequence"]: r for r in results}
                for task in members:
                    found = by_slug.get(task.sequence.slug)
                    if found is None:
                        summary = {"sequence": task.sequence.slug, "status": "failed", "error": "no result stored"}
                    else:
                        summary = {**found["metrics"], "status": found["status"], "error": found["error"]}
                    report(task, summary)
        except ClientError as exc:
            raise UserError(f"--via: {exc}") from None
        finally:
            self.service.close()
