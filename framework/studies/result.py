"""What every study returns: a dataclass whose fields are its results.

``summary()`` is the body of the study's ``summary.json``: every field, except
those declared with :func:`series` (arrays kept for the figures and the CSV
series, too large or too raw for a summary). A study computes; the report
layer (:mod:`framework.report`) turns the result into figures and tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields


def series(default=None):
    """A field for the report only: not serialised into ``summary.json``."""
    return field(default=default, metadata={"series": True}, repr=False)


@dataclass
class StudyResult:
    """Base of the study results."""

    def summary(self) -> dict:
        """The JSON-ready fields (numpy values are converted when written)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if not f.metadata.get("series")}

    def runs_not_ok(self) -> list[str]:
        """What did not end ok (a closed-loop run that diverged or failed), one line each; the runner writes
        everything, then exits with 1 if this is not empty."""
        return []
