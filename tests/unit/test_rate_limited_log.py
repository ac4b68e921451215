"""The rate-limited log of bad input (``mavlink_common.ratelimit``)."""

import logging

from mavlink_common.ratelimit import LogLimiter


def test_the_rate_limited_log_says_how_many_lines_it_held_back(caplog):
    now = [0.0]
    limited = LogLimiter(logging.getLogger("test.ratelimit"), 10.0, clock=lambda: now[0])
    with caplog.at_level(logging.INFO, logger="test.ratelimit"):
        for t in range(25):  # one event a second for 25 s
            now[0] = float(t)
            limited.log(logging.INFO, "kind", "event at %d", t)
        limited.log(logging.INFO, "other", "another kind")  # each kind has its own interval
    assert [r.getMessage() for r in caplog.records] == [
        "event at 0", "event at 10 (9 more since the last such line)", "event at 20 (9 more since the last such line)",
        "another kind"]
