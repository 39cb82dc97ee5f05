"""The learner's checkpoints: each one indexed and announced once it is on disk, and failed writes
(full disk, read-only folder) logged and counted, fatal only after ``max_checkpoint_failures`` in a row."""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from common.json_lines import append_json, cut_torn_line
from common.ppo.checkpoint import RUN_SETTINGS, list_checkpoints
from common.ppo.training import Checkpoints
from common.ppo.update import Learner
from common.run_config import recorded_settings
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, WireError
from common.wire.session import put

if TYPE_CHECKING:
    from services.learner.config import LearnerConfig

log = logging.getLogger("planrl.learner")


class CheckpointIndex:
    """Announcements of the checkpoints on disk, in ``<checkpoint_dir>/announcements.jsonl``; answers the
    ``checkpoints`` query so an evaluator that (re)starts late still sees every checkpoint kept."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / "announcements.jsonl"
        self._lock = threading.Lock()
        self._announcements: dict[int, CheckpointAnnouncement] = {}
        for number, line in cut_torn_line(self.path):
            try:
                announcement = CheckpointAnnouncement(**json.loads(line))
            except (json.JSONDecodeError, TypeError, WireError) as error:
                log.warning("%s line %d unreadable, ignored: %s", self.path, number, error)
                continue
            self._announcements[announcement.step] = announcement

    def add(self, announcement: CheckpointAnnouncement) -> None:
        with self._lock:
            self._announcements[announcement.step] = announcement
            with self.path.open("a") as stream:
                append_json(stream, dataclasses.asdict(announcement))

    def answer(self, query: zenoh.Query) -> None:
        existing = {str(path) for path in list_checkpoints(self.path.parent)}
        with self._lock:
            kept = [a for a in self._announcements.values() if a.path in existing]
        for announcement in sorted(kept, key=lambda a: a.step):
            query.reply(query.key_expr, encode(announcement))


class CheckpointsFailing(Exception):
    """Checkpoint writes failed max_checkpoint_failures times in a row."""


class AnnouncedCheckpoints(Checkpoints):
    """Checkpoints indexed and announced once on disk; a failed write is logged, and fatal only when it repeats."""

    def __init__(self, config: LearnerConfig) -> None:
        super().__init__(config.checkpoint_dir, config.checkpoint_every, config.keep_checkpoints,
                         {RUN_SETTINGS: recorded_settings(config)}, config.preset, config.env.settings)
        self.config = config
        self.index = CheckpointIndex(config.checkpoint_dir)
        self.session: zenoh.Session | None = None
        """Where announcements go, once it is open (a resume is checked before)."""
        self.write_failures = 0

    def save(self, learner: Learner, recent_returns: Iterable[float] = ()) -> Path | None:
        try:
            path = super().save(learner, recent_returns)
            announcement = CheckpointAnnouncement(learner.env_steps, learner.update_count, str(path), time.time())
            self.index.add(announcement)
        except OSError as error:
            self.saved_version = -1  # not indexed, nor announced: the loop writes it again at the end
            self.write_failures += 1
            log.error("version %d: %s; the newest good checkpoint is %s (failure %d in a row of %d allowed)",
                      learner.update_count, error, self.newest() or "none", self.write_failures,
                      self.config.max_checkpoint_failures)
            if self.write_failures >= self.config.max_checkpoint_failures:
                raise CheckpointsFailing(str(error)) from error
            return None
        self.write_failures = 0
        if self.session is not None:
            put(self.session, keys.checkpoint(self.config.wire.run, learner.env_steps), encode(announcement),
                "announcement")
        return path
