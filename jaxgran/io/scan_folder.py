"""Reading a scan folder (`jaxgran scan`, `jaxgran sweep`): its table `scan.csv` and its
summary `scan.json` (written by `study.scans.write_scan`), and the grouping of its rows into
series that differ only in the intruder's velocity. The figures (`report`) and the study
layer read scan folders through this module."""

from __future__ import annotations

import csv
import json
from pathlib import Path

__all__ = ["read_scan", "scan_summary", "series_by_key"]


def read_scan(folder: str | Path) -> list[dict]:
    """The rows of a scan folder's `scan.csv` (numbers as floats)."""
    with open(Path(folder) / "scan.csv") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        for k, v in row.items():
            try:
                row[k] = float(v)
            except (TypeError, ValueError):
                pass
    return rows


def scan_summary(folder: str | Path) -> dict:
    """A scan folder's `scan.json`: its varied keys (`axes`) and the fits per series."""
    return json.loads((Path(folder) / "scan.json").read_text())


def series_by_key(rows: list[dict], axes: list[str]) -> dict[tuple, list[dict]]:
    """Rows grouped by the varied keys other than the velocity."""
    others = [a for a in axes if a != "intruder.velocity"]
    series: dict = {}
    for row in rows:
        series.setdefault(tuple((a, row[a]) for a in others), []).append(row)
    return series
