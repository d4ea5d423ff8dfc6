"""Bad input and contained failures: counted, reported, never fatal. Sans-IO (time is given).

    incidents = Incidents()
    incidents.reject("ODOMETRY", "position not finite", now_us)     # a sample dropped at the boundary
    incidents.contained("ground link PARAM_SET", exc, now_us)       # a handler that raised, caught
    for severity, text in incidents.take_texts(now_us): ...         # the STATUSTEXTs that are due

A rejected sample is counted per kind (the message and what was wrong with it is the reason) and
reported in one STATUSTEXT per kind at most every `REPORT_INTERVAL_US` (the number since the last
report and the latest reason), as PX4 throttles its repeated sensor messages: a stream of bad samples
is one line every 10 s, not thousands. The counts are what SYS_STATUS reports (`errors_count1`
rejected samples, `errors_count2` contained exceptions) and every text goes to the ULog with the
other STATUSTEXTs.

A contained exception is a handler that raised although it should not (a bug reached by some
input): it is reported every time, as an ERROR STATUSTEXT naming where it happened and the
exception, and `on_contained` (the process shell: print the traceback) is called. The caller then
drops the message and goes on. With `AMV_STRICT_CONTAINMENT=1` in the environment (the test suite
sets it for itself and the processes it starts) a contained exception is raised again after it is
reported, so no test passes while a handler fails.
"""

from __future__ import annotations

import os
from collections import Counter
from typing import Callable

REPORT_INTERVAL_US = 10_000_000
STRICT_ENV = "AMV_STRICT_CONTAINMENT"
SEVERITY_ERROR, SEVERITY_WARNING = 3, 4  # MAV_SEVERITY


def strict() -> bool:
    """Contained exceptions are raised again (the test suite's setting)."""
    return os.environ.get(STRICT_ENV) == "1"


class Incidents:
    def __init__(self) -> None:
        self.rejected: Counter[str] = Counter()  # kind -> samples dropped, ever
        self.contained_count = 0
        self.last_contained: str | None = None
        self.on_contained: Callable[[str, BaseException], None] | None = None
        self._unreported: dict[str, tuple[int, str]] = {}  # kind -> (count since the last report, latest reason)
        self._reported_us: dict[str, int] = {}  # kind -> time of its last report
        self._texts: list[tuple[int, str]] = []

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def reject(self, kind: str, reason: str, now_us: int) -> None:
        """One sample of `kind` dropped because of `reason`."""
        self.rejected[kind] += 1
        n, _ = self._unreported.get(kind, (0, ""))
        self._unreported[kind] = (n + 1, reason)
        self._due(kind, now_us)

    def contained(self, where: str, exc: BaseException, now_us: int) -> None:
        """A handler raised `exc`; the caller has dropped what it was handling."""
        self.contained_count += 1
        text = f"Internal error in {where}: {type(exc).__name__}: {exc}"[:200]
        self.last_contained = text
        self._texts.append((SEVERITY_ERROR, text))
        if self.on_contained is not None:
            self.on_contained(where, exc)
        if strict():
            raise exc

    def _due(self, kind: str, now_us: int) -> None:
        last = self._reported_us.get(kind)
        if last is not None and 0 <= now_us - last < REPORT_INTERVAL_US:
            return
        n, reason = self._unreported.pop(kind)
        self._reported_us[kind] = now_us
        what = "sample" if n == 1 else "samples"
        self._texts.append((SEVERITY_WARNING, f"{kind}: {n} bad {what} dropped ({reason})"))

    def take_texts(self, now_us: int) -> list[tuple[int, str]]:
        """The STATUSTEXTs due now (severity, text), each once; also flushes throttled counts."""
        for kind in list(self._unreported):
            self._due(kind, now_us)
        out, self._texts = self._texts, []
        return out
