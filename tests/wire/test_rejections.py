"""Rejected messages: every one counted, each distinct reason of a source logged once."""

from __future__ import annotations

import logging

from common.wire.codec import Rejections
from common.wire.schema import WireError


def test_each_distinct_reason_of_a_source_is_logged_once(caplog):
    rejections = Rejections(max_reasons=3)
    with caplog.at_level(logging.WARNING, logger="common.wire.codec"):
        for size in (100, 200, 300):  # one reason, whatever the numbers in it
            rejections.record("actor-x", WireError(f"payload of {size} bytes is too large"))
        rejections.record("actor-x", WireError("schema version 9, expected 1"))  # a later reason shows
        rejections.record("actor-y", WireError("payload of 100 bytes is too large"))  # another source too
        for index in range(5):
            rejections.record("actor-x", ValueError(f"reason {'abcde'[index]}"))
    lines = [record.getMessage() for record in caplog.records]
    assert rejections.counts == {"actor-x": 9, "actor-y": 1} and rejections.total == 10
    assert sum("too large" in line and "actor-x" in line for line in lines) == 1
    assert any("schema version 9" in line for line in lines) and any("actor-y" in line for line in lines)
    assert "further reasons from actor-x are counted, not logged" in lines[-1]
    assert len(lines) == 5  # actor-x: too large, schema, a, then b with the cap line; actor-y: too large
