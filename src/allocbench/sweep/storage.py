"""What a sweep keeps of each cell.

sweep.md, sweep.csv and summary.csv are built from each cell's manifest.json and metrics.csv alone.
The per-step timeseries (timeseries/<allocator>.parquet) are most of a cell's bytes: ~0.44 kB per
allocator and control step, against ~10 kB for the rest of the cell. They are written while the cell
is flown and, unless the sweep runs with `keep_timeseries` (`allocbench sweep --keep-timeseries`),
deleted once every cell has been flown; the cell's manifest then says so (`"timeseries":
TIMESERIES_NOT_KEPT`). Such a cell counts as complete for --resume; `allocbench report` on it writes
its tables, the outcome table saying per allocator that its timeseries were not kept (the time plots
are empty).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

TIMESERIES_NOT_KEPT = "not kept (the sweep ran without --keep-timeseries)"


def timeseries_kept(manifest: dict[str, Any]) -> bool:
    """Does the results folder of this manifest keep its timeseries (every folder but a sweep cell's
    whose timeseries drop_timeseries removed)?"""
    return manifest.get("timeseries") != TIMESERIES_NOT_KEPT


def drop_timeseries(folder: Path) -> int:
    """Delete a cell folder's timeseries/<allocator>.parquet of the allocators its manifest lists (no
    other file), the timeseries/ folder if that leaves it empty, and mark the manifest; returns the
    bytes freed. A folder without a readable manifest, or already marked, is left as it is."""
    from ..results import ResultsError, atomic_write_text, file_stem, read_manifest

    folder = Path(folder)
    try:
        manifest = read_manifest(folder)
    except ResultsError:
        return 0
    if not timeseries_kept(manifest):
        return 0
    freed = 0
    for name in manifest.get("allocators", {}):
        path = folder / "timeseries" / f"{file_stem(name)}.parquet"
        if path.exists():
            freed += path.stat().st_size
            path.unlink()
    manifest["timeseries"] = TIMESERIES_NOT_KEPT
    atomic_write_text(folder / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")
    ts = folder / "timeseries"
    if ts.is_dir() and not any(ts.iterdir()):
        ts.rmdir()
    return freed


__all__ = ["TIMESERIES_NOT_KEPT", "drop_timeseries", "timeseries_kept"]
