"""Cumulative-penalty heatmaps of a campaign, one panel per controller (the paper's Fig. 4-7).

`heatmap_svg(con)` reads a campaign database (`gcs.campaign`) and draws, for each value of the
column axis (the controller), a grid of incline (rows, steepest on top) by impact speed
(columns); a cell's colour is its J summed over every other axis (seeds, ...), on a log scale
from J = 10 to J_fail = 20,000, and a cell with a failed flight is crossed. Each panel's title
carries its J_total and how many flights landed. Plain SVG, no plotting library.

    gcs report logs/campaigns/grid-5x5.sqlite --svg grid.svg
"""
from __future__ import annotations

import json
import math
import sqlite3
from xml.sax.saxutils import escape

from landing_contract.outcome import J_FAIL

from .campaign import column_of

__all__ = ["heatmap_svg", "colour"]

J_LOW = 10.0                       # the colour scale's lower end [J]
CELL = 34                          # px
# viridis at 0, 0.25, 0.5, 0.75, 1 (light = low penalty would invert the paper's convention:
# here dark purple is a good landing, yellow the failure penalty)
_STOPS = ((68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37))


def colour(J: float, n: int = 1) -> str:
    """Hex colour of a cell whose J is the sum over `n` flights (log scale per flight)."""
    per = max(J / max(n, 1), J_LOW)
    x = min(math.log(per / J_LOW) / math.log(J_FAIL / J_LOW), 1.0)
    i = min(int(x * (len(_STOPS) - 1)), len(_STOPS) - 2)
    f = x * (len(_STOPS) - 1) - i
    rgb = [round(a + (b - a) * f) for a, b in zip(_STOPS[i], _STOPS[i + 1])]
    return "#%02x%02x%02x" % tuple(rgb)


def _cells(con: sqlite3.Connection, x_axis: str, y_axis: str, col_axis: str):
    out: dict = {}
    for key, s, J, sc in con.execute("SELECT key, success, J, scenario FROM flights WHERE error IS NULL"):
        p = json.loads(key)
        if x_axis not in p or y_axis not in p or J is None:
            continue
        c = out.setdefault(column_of(p, sc, col_axis), {}).setdefault((p[y_axis], p[x_axis]),
                                                                      [0.0, 0, 0])
        c[0] += J
        c[1] += 1
        c[2] += int(bool(s))
    return out


def heatmap_svg(con: sqlite3.Connection, x_axis: str = "mission.impact_speed",
                y_axis: str = "world.incline_deg", col_axis: str = "controller.variant") -> str:
    cells = _cells(con, x_axis, y_axis, col_axis)
    if not cells:
        raise ValueError(f"no flights with both {x_axis!r} and {y_axis!r} as campaign axes")
    xs = sorted({x for c in cells.values() for _, x in c})
    ys = sorted({y for c in cells.values() for y, _ in c}, reverse=True)
    left, top, gap = 58, 40, 64
    pw, ph = CELL * len(xs), CELL * len(ys)
    width = left + len(cells) * (pw + gap) + 90
    height = top + ph + 52
    el = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
          f'font-family="sans-serif" font-size="11">',
          f'<rect width="{width}" height="{height}" fill="white"/>']
    for k, (name, grid) in enumerate(sorted(cells.items())):
        x0 = left + k * (pw + gap)
        total = sum(v[0] for v in grid.values())
        n = sum(v[1] for v in grid.values())
        ok = sum(v[2] for v in grid.values())
        el.append(f'<text x="{x0 + pw / 2}" y="{top - 22}" text-anchor="middle" '
                  f'font-weight="bold">{escape(name)}</text>')
        el.append(f'<text x="{x0 + pw / 2}" y="{top - 8}" text-anchor="middle">'
                  f'J_total = {total:,.1f} ({ok}/{n} landed)</text>')
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                if (y, x) not in grid:
                    continue
                J, m, landed = grid[(y, x)]
                cx, cy = x0 + j * CELL, top + i * CELL
                el.append(f'<rect class="cell" x="{cx}" y="{cy}" width="{CELL}" height="{CELL}" '
                          f'fill="{colour(J, m)}" stroke="white"><title>{escape(name)}: '
                          f'{y_axis} {y}, {x_axis} {x}: J = {J:,.1f}, {landed}/{m} landed'
                          f'</title></rect>')
                if landed < m:
                    el.append(f'<path class="fail" d="M{cx + 8},{cy + 8} L{cx + CELL - 8},'
                              f'{cy + CELL - 8} M{cx + CELL - 8},{cy + 8} L{cx + 8},'
                              f'{cy + CELL - 8}" stroke="white" stroke-width="2"/>')
        for j, x in enumerate(xs):
            el.append(f'<text x="{x0 + (j + 0.5) * CELL}" y="{top + ph + 14}" '
                      f'text-anchor="middle">{x:g}</text>')
        el.append(f'<text x="{x0 + pw / 2}" y="{top + ph + 32}" text-anchor="middle">'
                  f'{escape(x_axis.split(".")[-1])}</text>')
        if k == 0:
            for i, y in enumerate(ys):
                el.append(f'<text x="{x0 - 6}" y="{top + (i + 0.5) * CELL + 4}" '
                          f'text-anchor="end">{y:g}</text>')
            el.append(f'<text x="14" y="{top + ph / 2}" text-anchor="middle" '
                      f'transform="rotate(-90 14 {top + ph / 2})">'
                      f'{escape(y_axis.split(".")[-1])}</text>')
    # colour bar: J per flight, log scale
    bx = width - 70
    for t in range(60):
        J = J_LOW * (J_FAIL / J_LOW) ** (1 - t / 59)
        el.append(f'<rect x="{bx}" y="{top + t * ph / 60:.1f}" width="12" '
                  f'height="{ph / 60 + 0.5:.1f}" fill="{colour(J)}"/>')
    for J in (J_FAIL, 1000.0, 100.0, J_LOW):
        yy = top + ph * (1 - math.log(J / J_LOW) / math.log(J_FAIL / J_LOW))
        el.append(f'<text x="{bx + 16}" y="{yy + 4:.1f}">{J:,.0f}</text>')
    el.append(f'<text x="{bx}" y="{top - 8}">J / flight</text>')
    el.append("</svg>")
    return "\n".join(el) + "\n"
