"""The ETA a run shows (server.runs.run_eta, the CLI's bar and the run page read it): the running sequences'
pace so far carried over to their remaining frames and to the pending sequences."""

from __future__ import annotations

from datetime import datetime, timedelta

import pytest

from client.rest import _status_line, format_eta
from server.lifecycle import SequenceActivity
from server.runs import run_eta, seconds_per_frame
from server.schemas import SequenceProgressOut

T0 = datetime(2026, 1, 1, 12, 0, 0)


def running(name: str, done: int, total: int, elapsed_s: float) -> SequenceProgressOut:
    pace = seconds_per_frame(T0, T0 + timedelta(seconds=elapsed_s), done)
    assert pace is not None
    return SequenceProgressOut(
        sequence=name,
        status=SequenceActivity.RUNNING,
        frames_done=done,
        total=total,
        seconds_per_frame=pace,
        eta_s=(total - done) * pace,
    )


def pending(name: str) -> SequenceProgressOut:
    return SequenceProgressOut(sequence=name, status=SequenceActivity.PENDING)


def test_the_pace_is_time_since_the_claim_over_frames_done():
    assert seconds_per_frame(T0, T0 + timedelta(seconds=30), 10) == 3.0
    assert seconds_per_frame(T0, T0 + timedelta(seconds=30), 0) is None  # no frame yet: no pace
    assert seconds_per_frame(None, T0, 5) is None


def test_a_runs_eta_adds_the_pending_sequences_at_the_running_ones_pace():
    one = running("a", done=30, total=120, elapsed_s=60)  # 2 s a frame: 180 s left, 240 s a sequence
    assert run_eta([one]) == pytest.approx(180.0)
    assert run_eta([one, pending("b")]) == pytest.approx(180.0 + 240.0)
    two = running("b", done=60, total=120, elapsed_s=60)  # 1 s a frame: 60 s left, 120 s a sequence
    # two at once: the slower one's 180 s, then two pending ones side by side at the mean 180 s a sequence
    assert run_eta([one, two, pending("c"), pending("d")]) == pytest.approx(180.0 + 180.0)
    assert run_eta([pending("a"), pending("b")]) is None  # nothing runs: no pace to go by


def test_the_cli_line_counts_whole_sequences_and_shows_the_eta():
    assert [format_eta(s) for s in (None, 0.4, 42, 125, 3600 + 5 * 60)] == [
        "",
        "ETA 1 s",
        "ETA 42 s",
        "ETA 2 min",
        "ETA 1 h 05 min",
    ]
    run = {
        "status": "running",
        "eta_s": 125.0,
        "sequences": [
            {"sequence": "room-a", "status": "succeeded"},
            {"sequence": "room-b", "status": "running", "frames_done": 42, "total": 120, "stage": "tracking"},
        ],
    }
    assert _status_line(run) == "1/2 sequences, ETA 2 min, running: room-b 42/120 tracking"
    done = {**run, "status": "succeeded", "sequences": [{"sequence": s, "status": "succeeded"} for s in "ab"]}
    assert _status_line(done) == "2/2 sequences, succeeded"
