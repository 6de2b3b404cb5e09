"""What every study shares: output folder, crash-safe time-series files, summary.json, the printed table."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

os.environ.setdefault("MUJOCO_GL", "egl")


def base_parser(description: str, seed: bool = True) -> argparse.ArgumentParser:
    """An argument parser with the options every study takes: --out, --quick, --seed (not for a study whose
    seeds are fixed, `seed=False`)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--quick", action="store_true", help="a run small enough for a test")
    if seed:
        parser.add_argument("--seed", type=int, default=0, help="seed of every random generator")
    return parser


def prepare_out(path: Path) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def new_recording_dir(out: Path, name: str) -> Path:
    """`out / name` for a hardware recording, or `name-2`, `name-3`, ... when a rerun of the study finds the
    earlier one there (a backend never overwrites a recording)."""
    path, k = Path(out) / name, 1
    while path.exists() and any(path.iterdir()):
        k += 1
        path = Path(out) / f"{name}-{k}"
    return path


class TimeSeriesWriter:
    """A CSV time series written as the run goes, flushed at least every `flush_s` seconds of wall
    time, so a killed run leaves every sample up to its last flush readable (at most `flush_s` before the
    last write; `close` writes the rest). Columns are fixed at creation;
    values are SI unless the column name says otherwise."""

    def __init__(self, path: Path, columns: Sequence[str], flush_s: float = 1.0) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self._file: IO[str] = open(self.path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._writer = csv.writer(self._file)
        self._writer.writerow(self.columns)
        self._file.flush()
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.rows = 0

    def write(self, values: Sequence[float]) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"row has {len(values)} values for {len(self.columns)} columns in {self.path}")
        self._writer.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in values])
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            self.flush()
            self._last_flush = now

    def flush(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> TimeSeriesWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _clean(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_summary(out: Path, summary: Mapping[str, Any]) -> Path:
    """Write `summary.json` (non-finite numbers become null)."""
    path = Path(out) / "summary.json"
    path.write_text(json.dumps(_clean(summary), indent=2, sort_keys=False) + "\n")
    return path


def print_table(title: str, rows: Iterable[tuple[str, Any]]) -> None:
    """Print a short two-column table of figures."""
    rows = list(rows)
    width = max((len(k) for k, _ in rows), default=10)
    print(f"\n{title}")
    print("-" * (width + 16))
    for key, value in rows:
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")
    print("-" * (width + 16))
