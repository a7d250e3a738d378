"""Evaluation suites (SPEC §5). Tuning and calibration use seeds from 100 000 up, never these."""

from __future__ import annotations

SUITES = {"paper": (0, 100), "large": (1000, 2000)}
CALIBRATION_START = 100_000


def parse_seeds(suite: str | None = None, seeds: str | None = None) -> list[int]:
    """Seeds of a named suite, or of ``seeds = "START:STOP"`` (half-open, like Python ranges)."""
    if seeds:
        try:
            start_text, stop_text = seeds.split(":")
            start, stop = int(start_text), int(stop_text)
        except ValueError:
            raise ValueError(f"seeds must look like START:STOP, got {seeds!r}") from None
        if not 0 <= start < stop:
            raise ValueError(f"seeds range must satisfy 0 <= START < STOP, got {seeds!r}")
        return list(range(start, stop))
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; choose one of {sorted(SUITES)} or give seeds")
    start, stop = SUITES[suite]
    return list(range(start, stop))


def calibration_seeds(seeds: str) -> list[int]:
    """The seeds of ``"START:STOP"``, refused unless all are calibration seeds (>= 100 000), so
    that no tuning or diagnostic script can touch a suite."""
    chosen = parse_seeds(None, seeds)
    if chosen[0] < CALIBRATION_START:
        raise ValueError(f"use calibration seeds (>= {CALIBRATION_START}), got {seeds!r}")
    return chosen
