"""What a read of decoded messages skipped (undecodable payloads), counted per topic and
reason for the caller to report (``raspectloc info --check``)."""

from __future__ import annotations

import logging
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__package__)  # one logger for the recording package, as before the split


@dataclass(frozen=True)
class SkippedMessage:
    """One message a read skipped: topic, log time [ns], short reason, the codec's full text."""

    topic: str
    log_time_ns: int
    reason: str
    detail: str


_REASON_TAIL = re.compile(r", got .*$| \(.*$", re.DOTALL)


def skip_reason(err: Exception) -> str:
    """A short reason for counting: the codec's message without the offending value (``got
    ...``) or detail in parentheses, so alike failures count together."""
    text = _REASON_TAIL.sub("", str(err)).strip()
    return text[:120] or type(err).__name__


@dataclass
class SkippedMessages:
    """What a read of decoded messages skipped, for the caller to report.

    Pass one to :func:`iter_messages` (``skipped=``) and look at it once the iteration is done
    (or while it runs). ``counts`` is (topic, reason) -> number of messages; ``listed`` holds
    the first ``max_listed`` of them with their log times; ``decoded`` counts the messages that
    were yielded. Each topic's first skip is logged as a warning (with the file, the log time
    and the codec's message), and the end of a read that skipped any logs a summary.
    """

    max_listed: int = 10_000
    decoded: int = 0
    counts: Counter[tuple[str, str]] = field(default_factory=Counter)
    listed: list[SkippedMessage] = field(default_factory=list)
    _logged: set[str] = field(default_factory=set, repr=False)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def by_topic(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (topic, _reason), n in self.counts.items():
            out[topic] += n
        return dict(sorted(out.items()))

    def add(self, path: str | Path, topic: str, log_time_ns: int, err: Exception) -> None:
        reason = skip_reason(err)
        self.counts[(topic, reason)] += 1
        if len(self.listed) < self.max_listed:
            self.listed.append(SkippedMessage(topic, log_time_ns, reason, str(err)))
        if topic not in self._logged:
            self._logged.add(topic)
            log.warning(
                "%s: skipping undecodable %s message at log time %d ns (further ones on this "
                "topic are counted, not logged): %s",
                path, topic, log_time_ns, err,
            )  # fmt: skip

    def summary(self) -> str:
        """One line: decoded and skipped counts, skipped per topic."""
        line = f"{self.decoded} messages decoded, {self.total} undecodable"
        if self.total:
            line += " (" + ", ".join(f"{t} {n}" for t, n in self.by_topic().items()) + ")"
        return line

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``raspectloc info --check --json`` prints it as ``check``)."""
        return {
            "decoded": self.decoded,
            "undecodable": self.total,
            "by_topic": self.by_topic(),
            "by_reason": [
                {"topic": t, "reason": r, "count": n} for (t, r), n in sorted(self.counts.items())
            ],
            "messages": [
                {
                    "topic": s.topic,
                    "log_time_ns": s.log_time_ns,
                    "reason": s.reason,
                    "detail": s.detail,
                }
                for s in self.listed
            ],  # fmt: skip
            "listed_all": len(self.listed) == self.total,
        }
