"""How an allocator looks in every figure: a pure function of its name.

`allocator_style(name)` gives the same colour, line style and marker to an allocator in every figure
of every run (the report's, the sweep's): a fixed palette and marker for the built-in names, the
built-in colour lightened, dashed and with hollow markers for `qpsolvers:<name>`, and an md5-derived
colour and marker (dash-dot) for anything else (plug-ins). Markers sit every tenth of the axes
diagonal, shifted by a name-dependent offset, so that allocators whose lines coincide (the exact
ones) stay distinguishable.

`history_subset(names)` picks the allocators of the thrust-history plot: at most HISTORY_MAX
(overlaid force traces stop being readable beyond that), in palette order — the paper's pinv and
admm first —, then the rest in run order.
"""

from __future__ import annotations

import colorsys
import hashlib
from collections.abc import Sequence
from typing import Any

HISTORY_MAX = 6

# Built-in allocators, in the priority order used to pick the thrust-history subset.
PALETTE: dict[str, str] = {
    "pinv": "#d62728",  # red
    "admm": "#1f77b4",  # blue
    "pinv-scaled": "#8c564b",  # brown
    "pinv-redistributed": "#e377c2",  # pink
    "admm-box": "#17becf",  # cyan
    "wls": "#7f7f7f",  # grey
    "daqp": "#2ca02c",  # green
    "osqp": "#ff7f0e",  # orange
    "proxqp": "#9467bd",  # purple
    "piqp": "#bcbd22",  # olive
    "clarabel": "#393b79",  # indigo
    "quadprog": "#637939",  # moss
    "highs": "#843c39",  # maroon
    "qpalm": "#e7ba52",  # mustard
    "power-optimal": "#00a087",  # teal
    "ardusub": "#b15928",  # rust
    "ardusub-vectored": "#fb9a99",  # salmon
    "px4-sequential": "#6a3d9a",  # dark purple
    "sequential-desaturation-6dof": "#cab2d6",  # lavender
    "uuv-thruster-manager": "#a6761d",  # ochre
}
QPSOLVERS_PREFIX = "qpsolvers:"
MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "*", "h", "p", "d", "8")
MARK_EVERY = 0.1  # markers per line: one every tenth of the axes diagonal


def _lighten(hex_color: str, amount: float) -> str:
    r, g, b = (int(hex_color[i : i + 2], 16) / 255 for i in (1, 3, 5))
    mix = [c + (1 - c) * amount for c in (r, g, b)]
    return "#" + "".join(f"{round(c * 255):02x}" for c in mix)


def _hash_color(name: str) -> str:
    digest = hashlib.md5(name.encode("utf-8")).digest()
    hue = int.from_bytes(digest[:2], "big") / 65536
    sat = 0.55 + 0.35 * digest[2] / 255
    val = 0.50 + 0.30 * digest[3] / 255
    return "#" + "".join(f"{round(c * 255):02x}" for c in colorsys.hsv_to_rgb(hue, sat, val))


def _markers(index: int) -> dict[str, Any]:
    """Marker of style number `index` and its offset along the line (so coinciding lines show each one)."""
    start = MARK_EVERY * (index * 3 % 10) / 10
    return {"marker": MARKERS[index % len(MARKERS)], "markevery": (start, MARK_EVERY), "markersize": 4}


def allocator_style(name: str) -> dict[str, Any]:
    """Colour, line style and marker of an allocator: a pure function of its name (see module docstring)."""
    rank = list(PALETTE)
    base = name[len(QPSOLVERS_PREFIX) :] if name.startswith(QPSOLVERS_PREFIX) else None
    if name in PALETTE:
        return {"color": PALETTE[name], "linestyle": "-", **_markers(rank.index(name))}
    if base in PALETTE:
        return {
            "color": _lighten(PALETTE[base], 0.4),
            "linestyle": (0, (5, 2)),
            **_markers(rank.index(base) + 5),
            "markerfacecolor": "none",
        }
    digest = hashlib.md5(name.encode("utf-8")).digest()
    return {"color": _hash_color(name), "linestyle": "-.", **_markers(digest[4])}


def allocator_color(name: str) -> str:
    return allocator_style(name)["color"]


def history_subset(names: Sequence[str], limit: int = HISTORY_MAX) -> list[str]:
    """The allocators drawn in the thrust-history plot: palette order first, then run order."""
    rank = {n: i for i, n in enumerate(PALETTE)}

    def key(item):
        i, n = item
        base = n[len(QPSOLVERS_PREFIX) :] if n.startswith(QPSOLVERS_PREFIX) else n
        if n in rank:
            return (0, rank[n], i)
        if base in rank:
            return (1, rank[base], i)
        return (2, 0, i)

    chosen = {n for _, n in sorted(enumerate(names), key=key)[:limit]}
    return [n for n in names if n in chosen]


__all__ = ["PALETTE", "HISTORY_MAX", "QPSOLVERS_PREFIX", "allocator_style", "allocator_color", "history_subset"]
