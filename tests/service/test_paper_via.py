"""`nerfslam paper --via URL`: a table's runs submitted to a service over real HTTP, their results collected.

No worker runs here: a thread stores each submitted run's results as a worker would (finish_with_results), so
the test follows the executor's whole path: submit, follow, read the results, keep them for --resume.
"""

from __future__ import annotations

import threading
import time

from sqlalchemy import select

from engine.config import load_config
from engine.paper.runner import SequenceRef, Task, run_tasks, stored_result
from engine.paper.tables import Dataset
from server import models
from server.db import session_scope
from tests.support.live import served
from tests.support.service import TINY_ENGINE, finish_with_results

TINY_DATASET = Dataset("tiny", "Tiny", "tiny", (("plane-a", "plane-a"), ("plane-b", "plane-b")), "lab")


def finish_queued_runs(api, stop: threading.Event) -> None:
    """What a worker stores once it ran a run's sequences: a result per sequence, the run succeeded."""
    while not stop.is_set():
        with session_scope(api.services.factory) as s:
            queued = s.scalars(select(models.Run.id).where(models.Run.status == "queued")).all()
        for run_id in queued:
            finish_with_results(api, run_id, {"ate_cm": 1.25, "procedural_psnr": 20.5})
        time.sleep(0.1)


def test_rows_run_on_the_service_and_come_back_as_results(settings, tiny_root, tmp_path, monkeypatch):
    import server.paper_via

    monkeypatch.setattr(server.paper_via, "POLL_S", 0.2)
    config = load_config("quick", overrides=TINY_ENGINE).model_dump(mode="json")
    dense = {**config, "field": {**config["field"], "type": "dense"}}
    tasks = [
        Task("row-a", "run", SequenceRef(TINY_DATASET, slug, None), dense, tmp_path / "runs" / "row-a" / slug)
        for slug in ("plane-a", "plane-b")
    ]
    for live in served(settings, tiny_root):
        api = live.api
        stop = threading.Event()

        thread = threading.Thread(target=finish_queued_runs, args=(api, stop), daemon=True)
        thread.start()
        try:
            results = run_tasks(tasks, resume=False, jobs=1, protocol="paper", eval_samples=1000,
                                via=live.base, token=api.token)  # fmt: skip
        finally:
            stop.set()
            thread.join(timeout=5)
        with session_scope(api.services.factory) as s:
            runs = s.scalars(select(models.Run)).all()
            # one run for the row, on its two sequences, with the row's config
            assert len(runs) == 1 and runs[0].submission.sequence_slugs == ["plane-a", "plane-b"]
            assert runs[0].submission.scenario.slug == "tiny"
    for task in tasks:
        summary = results[task]
        assert summary["status"] == "succeeded" and summary["sequence"] == task.sequence.slug
        assert summary["ate_cm"] == 1.25 and summary["procedural_psnr"] == 20.5
        assert stored_result(task) == summary  # kept for --resume
