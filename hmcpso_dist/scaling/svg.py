"""Small SVG line plots (matplotlib is not a dependency): one x axis, several named series."""

from __future__ import annotations

import html
import math

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f")


def line_plot(title: str, x_label: str, y_label: str, series: dict[str, list[tuple[float, float]]],
              width: int = 560, height: int = 340) -> str:
    """An SVG document: each series a polyline with dots, linear axes from zero, a legend.

    Parameters
    ----------
    series : dict of str to list of (x, y)
        Points of each line; NaN values are left out.
    """
    points = [(x, y) for line in series.values() for x, y in line if not (math.isnan(x) or math.isnan(y))]
    x_max = max((x for x, _ in points), default=1.0) or 1.0
    y_max = max((y for _, y in points), default=1.0) * 1.1 or 1.0
    left, right, top, bottom = 64, 150, 30, 44
    plot_w, plot_h = width - left - right, height - top - bottom

    def at(x: float, y: float) -> tuple[float, float]:
        return left + x / x_max * plot_w, top + plot_h - y / y_max * plot_h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
           f'font-size="11"><rect width="100%" height="100%" fill="white"/>',
           f'<text x="{width / 2}" y="16" text-anchor="middle" font-size="13">{html.escape(title)}</text>',
           f'<line x1="{left}" y1="{top + plot_h}" x2="{left + plot_w}" y2="{top + plot_h}" stroke="black"/>',
           f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + plot_h}" stroke="black"/>']
    for k in range(5):
        xv, yv = x_max * k / 4, y_max * k / 4
        px, _ = at(xv, 0)
        _, py = at(0, yv)
        out.append(f'<text x="{px:.1f}" y="{top + plot_h + 14}" text-anchor="middle">{xv:.3g}</text>')
        out.append(f'<text x="{left - 4}" y="{py + 4:.1f}" text-anchor="end">{yv:.3g}</text>')
    out.append(f'<text x="{left + plot_w / 2}" y="{height - 8}" text-anchor="middle">{html.escape(x_label)}</text>')
    out.append(f'<text x="14" y="{top + plot_h / 2}" text-anchor="middle" '
               f'transform="rotate(-90 14 {top + plot_h / 2})">{html.escape(y_label)}</text>')
    for n, (name, line) in enumerate(series.items()):
        colour = COLOURS[n % len(COLOURS)]
        xy = [at(x, y) for x, y in sorted(line) if not (math.isnan(x) or math.isnan(y))]
        if xy:
            out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="'
                       + " ".join(f"{px:.1f},{py:.1f}" for px, py in xy) + '"/>')
            out += [f'<circle cx="{px:.1f}" cy="{py:.1f}" r="2.5" fill="{colour}"/>' for px, py in xy]
        ly = top + 12 + 16 * n
        out.append(f'<line x1="{left + plot_w + 10}" y1="{ly}" x2="{left + plot_w + 28}" y2="{ly}" '
                   f'stroke="{colour}" stroke-width="2"/>')
        out.append(f'<text x="{left + plot_w + 32}" y="{ly + 4}">{html.escape(name)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"
