"""What an import found and did: :class:`ImportReport`, its :class:`Message` lines, and the
row-range and plural wording every importer's messages share."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from muscle_jax.stimulation import StimulationTimes


@dataclass(frozen=True)
class Message:
    """One finding of an import.

    Attributes:
      level: ``"warning"`` (something in the data may be wrong: look at it) or ``"note"`` (what
        the importer did).
      text: the message, naming the file, rows, columns or trial.
      trial: the id of the trial it concerns, or ``None`` for the whole file.
    """

    level: str
    text: str
    trial: str | None = None


@dataclass
class ImportReport:
    """What :func:`~muscle_jax.importers.wide.import_wide` found and did.

    Attributes:
      source: the export read.
      messages: warnings and notes, in the order found.
      stimulation: per stimulated trial id, ``(on_s, off_s)`` (s).
      inferred: per trial the stimulation was inferred from, the times inferred from it alone.
      stimulation_source: how the stimulation times were found (text).
    """

    source: Path
    messages: list[Message] = field(default_factory=list)
    stimulation: dict[str, tuple[float, float]] = field(default_factory=dict)
    inferred: dict[str, StimulationTimes] = field(default_factory=dict)
    stimulation_source: str = ""

    def add(self, level: str, text: str, trial: str | None = None) -> None:
        """Record a message."""
        self.messages.append(Message(level, text, trial))

    @property
    def warnings(self) -> list[Message]:
        """The warnings only."""
        return [m for m in self.messages if m.level == "warning"]

    def lines(self) -> list[str]:
        """``"warning: ..."`` and ``"note: ..."``, one line per message."""
        return [f"{m.level}: {m.text}" for m in self.messages]

    def for_trial(self, trial_id: str) -> list[str]:
        """The messages about one trial, as ``"warning: ..."`` lines."""
        return [f"{m.level}: {m.text}" for m in self.messages if m.trial == trial_id]


def ranges(rows: Sequence[int], limit: int = 6) -> str:
    """Row numbers as ranges: ``"12, 40-45, 1502-15573"`` (the first ``limit`` ranges)."""
    spans: list[list[int]] = []
    for r in rows:
        if spans and r == spans[-1][1] + 1:
            spans[-1][1] = r
        else:
            spans.append([r, r])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans[:limit])
    if len(spans) > limit:
        text += f" and {len(spans) - limit} more range(s)"
    return text


def plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")
