"""Which announced checkpoint the evaluator scores next, and which announced files it may open.

An announcement is a claim from the network, which may be shared: only a ``checkpoint_<n>.pt`` file
directly inside the run's checkpoint folder is opened, after resolving the path (so a symlink out of the
folder is refused too).
"""

from __future__ import annotations

import bisect
import threading
from pathlib import Path

from common.ppo.checkpoint import CHECKPOINT_NAME
from common.results import ResultStore
from common.wire.codec import Rejections, decode
from common.wire.schema import CheckpointAnnouncement, WireError


def checkpoint_inside(announced: str, folder: Path) -> Path:
    """The announced checkpoint file if it lies directly inside ``folder`` once resolved; WireError otherwise."""
    path = Path(announced).resolve()
    if path.parent != folder.resolve() or not CHECKPOINT_NAME.match(path.name):
        raise WireError(f"checkpoint path {announced!r} is not a checkpoint file inside {folder}")
    return path


class Pending:
    """Announced checkpoints not yet evaluated (from broadcasts and from queries), each inside ``folder``,
    handed out by the evaluation schedule (``next``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._by_step: dict[int, CheckpointAnnouncement] = {}
        self._lock = threading.Lock()
        self.rejections = Rejections()

    def offer(self, source: str, payload: bytes) -> None:
        try:
            announcement = decode(payload, CheckpointAnnouncement)
            checkpoint_inside(announcement.path, self.folder)
        except WireError as error:
            self.rejections.record(source, error)
            return
        with self._lock:
            self._by_step.setdefault(announcement.step, announcement)

    def next(self, done: ResultStore, every: int, last_step: int = 0) -> CheckpointAnnouncement | None:
        """The checkpoint to score next, or None when none is due.

        The newest, when it lies at least ``every`` env steps past the newest scored one (the evaluator
        has fallen behind the learner); otherwise the one farthest from every scored checkpoint, if that
        is at least ``every`` (filling the gaps left while behind). Checkpoints closer than ``every`` to a
        scored one are never due and are dropped. The untrained step 0 counts as scored without being
        driven: its score says nothing, and the first score, at ``every``, leaves training the cores while
        it starts (a first score at step 2048 took 25 minutes of a busy 2-core machine on NoCrash).
        ``every`` 0: all, newest first. A checkpoint at or past ``last_step`` (the learner's budget, when
        known) is the run's last: always due, so that a run's final policy has a score.
        """
        least = max(every, 1)
        with self._lock:
            for step in [step for step in self._by_step if step in done or (every > 0 and step == 0)]:
                del self._by_step[step]
            if not self._by_step:
                return None
            steps = {result.step for result in done.all()}
            scored = sorted(steps | {0} if every > 0 else steps)
            newest = max(self._by_step)
            if not scored or newest - scored[-1] >= least or 0 < last_step <= newest:
                return self._by_step.pop(newest)

            def distance(step: int) -> int:
                k = bisect.bisect_left(scored, step)
                return min(abs(step - scored[j]) for j in (k - 1, k) if 0 <= j < len(scored))

            for step in [step for step in self._by_step if distance(step) < least]:
                del self._by_step[step]
            if not self._by_step:
                return None
            return self._by_step.pop(max(self._by_step, key=lambda step: (distance(step), step)))
