"""Learning curves: a training run's ``metrics.csv`` drawn as a small standalone SVG (no plotting library needed).

    python -m policies.training.curves runs/n6/metrics.csv runs/n6/learning_curve.svg

Episode EE (kbit/J) per episode, thin, and its 10-episode moving average, thick; epsilon on a second scale.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

__all__ = ["learning_curve_svg"]


def learning_curve_svg(metrics_csv: str | Path, title: str = "") -> str:
    rows = list(csv.DictReader(Path(metrics_csv).open()))
    if not rows:
        raise ValueError(f"{metrics_csv} holds no episodes")
    ee = [float(r["ee_bpj"]) / 1e3 for r in rows]
    eps = [float(r["epsilon"]) for r in rows]
    avg = [sum(ee[max(0, i - 9): i + 1]) / len(ee[max(0, i - 9): i + 1]) for i in range(len(ee))]
    w, h, left, bottom, top, right = 720, 360, 70, 40, 30, 60
    top_ee = max(ee) * 1.05
    n = len(ee)

    def x(i: int) -> float:
        return left + (w - left - right) * (i / max(1, n - 1))

    def y(v: float, hi: float) -> float:
        return h - bottom - (h - bottom - top) * (v / hi if hi else 0)

    def line(values: list[float], hi: float, style: str) -> str:
        points = " ".join(f"{x(i):.1f},{y(v, hi):.1f}" for i, v in enumerate(values))
        return f'<polyline fill="none" {style} points="{points}"/>'

    ticks = []
    for k in range(6):
        v = top_ee * k / 5
        ticks.append(f'<text x="{left - 8}" y="{y(v, top_ee) + 4:.1f}" text-anchor="end">{v:.0f}</text>')
        ticks.append(f'<line x1="{left}" x2="{w - right}" y1="{y(v, top_ee):.1f}" y2="{y(v, top_ee):.1f}" '
                     f'stroke="#ddd"/>')
    for k in range(6):
        i = round((n - 1) * k / 5)
        ticks.append(f'<text x="{x(i):.1f}" y="{h - bottom + 18}" text-anchor="middle">{i + 1}</text>')
    ticks.append(f'<text x="{w - right + 8}" y="{y(1.0, 1.0) + 4:.1f}">1.0</text>')
    ticks.append(f'<text x="{w - right + 8}" y="{y(0.0, 1.0) + 4:.1f}">0.0</text>')
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">'
        f'<rect width="{w}" height="{h}" fill="white"/>{"".join(ticks)}'
        + line(ee, top_ee, 'stroke="#9ab" stroke-width="1"')
        + line(avg, top_ee, 'stroke="#147" stroke-width="2.5"')
        + line(eps, 1.0, 'stroke="#c63" stroke-width="1.5" stroke-dasharray="5,4"')
        + f'<text x="{left}" y="18" font-size="14">{title or "MAD-DDQN training"}: episode EE (kbit/J), '
          f'10-episode mean; epsilon dashed (right)</text>'
        + f'<text x="{(w + left - right) / 2}" y="{h - 6}" text-anchor="middle">episode</text></svg>\n'
    )


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (2, 3):
        print("usage: python -m policies.training.curves METRICS.csv OUT.svg [TITLE]", file=sys.stderr)
        return 2
    Path(args[1]).write_text(learning_curve_svg(args[0], args[2] if len(args) == 3 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
