"""An API process follows the board epoch: when it moves (a run of any process finished, was rerun, cancelled or
published), the boards this process has read move to their next snapshot at once, in a thread of their own, so a
finished run is on every API process's board without a reader asking first and waiting for the move.

On PostgreSQL the transaction that advances the epoch notifies EPOCH_CHANNEL (server.boards.state, delivered at
its commit) and the follower listens on a connection of its own; on SQLite (one machine) it reads the epoch every
POLL_S. Either way it looks at least every IDLE_S, and a lost connection is opened again: meanwhile readers move
the boards themselves (server.boards.cache), as they do in a process without a follower.
"""

from __future__ import annotations

import logging
import os
import select
import threading

from server.boards.state import EPOCH_CHANNEL
from server.db import session_scope
from server.services import Services

log = logging.getLogger(__name__)

POLL_S = 0.05  # SQLite: how often the epoch is read
IDLE_S = 1.0  # PostgreSQL: the longest wait for a notification before the epoch is read anyway
RETRY_S = 2.0  # after a failure (the database restarting, say)


class Follower:
    """A daemon thread that keeps the boards of `services.boards` at the database's epoch."""

    def __init__(self, services: Services) -> None:
        self.services = services
        self._stop = threading.Event()
        self._wake = os.pipe()  # stop() writes to it: a wait for a notification ends at once
        self._thread = threading.Thread(target=self._run, name="board-follower", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        os.write(self._wake[1], b"x")
        self._thread.join(timeout=IDLE_S + 1)
        for end in self._wake:
            os.close(end)

    def catch_up(self) -> None:
        """Move every board this process has read to the current epoch (nothing to do where it is there)."""
        with session_scope(self.services.factory) as session:
            self.services.boards.follow(session, self.services.manifest)

    def _run(self) -> None:
        postgresql = self.services.engine.dialect.name == "postgresql"
        while not self._stop.is_set():
            try:
                self._listen() if postgresql else self._poll()
            except Exception:
                log.exception("following the board epoch failed; readers move the boards meanwhile")
                self._stop.wait(RETRY_S)

    def _poll(self) -> None:
        while not self._stop.wait(POLL_S):
            self.catch_up()

    def _listen(self) -> None:
        # a connection of the follower's own, outside the pool: it stays in LISTEN for the process's life
        raw = self.services.engine.raw_connection()
        connection = raw.driver_connection
        assert connection is not None, "a connection just checked out is open"
        raw.detach()
        try:
            connection.autocommit = True
            with connection.cursor() as cursor:
                cursor.execute(f"LISTEN {EPOCH_CHANNEL}")
            while not self._stop.is_set():
                self.catch_up()
                select.select([connection, self._wake[0]], [], [], IDLE_S)
                connection.poll()
                connection.notifies.clear()  # one catch-up covers every epoch noted so far
        finally:
            connection.close()
