"""The legend panel of the 3D view (HTML): vector magnitudes and per-coil current gauges."""

from __future__ import annotations

import html
import math

from server.view3d.geometry import gauge_colour


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def legend_html(b_mt: float, tau_un_m: float, currents_a: list[float], limit_a: float,
                coil_names: list[str], coil_colours: list[tuple[int, int, int]],
                vector_colours: dict[str, tuple[int, int, int]], trail_s: float) -> str:
    """HTML of the legend: |b| (mT) and |τ| (µN m) next to their arrow colours, one gauge per
    coil (|i| against the limit; the bar turns green → amber → red as |i| nears the limit)."""
    sw = ("display:inline-block;width:18px;height:4px;border-radius:2px;vertical-align:middle;"
          "margin-right:6px;background:{}")
    rows = [
        f'<div><span style="{sw.format(_hex(vector_colours["n"]))}"></span>tip direction n'
        f' <span style="opacity:.7">(trail: last {trail_s:.0f} s)</span></div>',
        f'<div><span style="{sw.format(_hex(vector_colours["b"]))}"></span>field b '
        f'<b data-legend="b_mT">{b_mt:.2f} mT</b></div>',
        f'<div><span style="{sw.format(_hex(vector_colours["tau"]))}"></span>torque τ '
        f'<b data-legend="tau_uNm">{tau_un_m:.2f} µN m</b></div>',
        '<div style="opacity:.7;font-size:11px;margin:2px 0 6px">arrow length: log of magnitude;'
        ' markers not to scale</div>',
    ]
    for k, i in enumerate(currents_a):
        frac = min(abs(i) / limit_a, 1.0) if limit_a > 0 else 0.0
        name = html.escape(coil_names[k] if k < len(coil_names) else f"coil {k}")
        dot = _hex(coil_colours[k % len(coil_colours)])
        rows.append(
            f'<div data-gauge="{k}" style="display:grid;grid-template-columns:58px 1fr 74px;gap:6px;'
            f'align-items:center;margin:2px 0">'
            f'<span><span style="color:{dot}">●</span> {name}</span>'
            f'<span style="height:9px;background:#3a3a3a;border-radius:3px;overflow:hidden">'
            f'<span style="display:block;height:100%;width:{100 * frac:.0f}%;'
            f'background:{_hex(gauge_colour(frac))}"></span></span>'
            f'<span style="text-align:right;font-variant-numeric:tabular-nums">{i:+.1f} / {limit_a:.0f} A</span>'
            '</div>')
    return '<div style="font-size:12px;line-height:1.5">' + "".join(rows) + "</div>"


def ring_legend_html(ring_colours: dict[str, tuple[int, int, int]], mm_per_un_m: float,
                     least_un_m: tuple[float, float] | None) -> str:
    """HTML of the headroom ring's legend: its two colours, its scale (mm of radius per µN m)
    and the least headroom of each (µN m; "–" without a pose)."""
    sw = ("display:inline-block;width:18px;height:4px;border-radius:2px;vertical-align:middle;"
          "margin-right:6px;background:{}")
    least = least_un_m or (math.nan, math.nan)
    rows = [f'<div><span style="{sw.format(_hex(ring_colours[k]))}"></span>headroom, {label} '
            f'<span style="opacity:.7">least</span> <b data-legend="headroom_{k}_uNm">'
            f'{"–" if not math.isfinite(v) else f"{v:.2f} µN m"}</b></div>'
            for (k, label), v in zip((("constrained", "constrained"), ("pinv", "pinv")), least, strict=True)]
    rows.append(f'<div data-legend="ring_scale" style="opacity:.7;font-size:11px;margin:2px 0 6px">'
                f'ring radius to scale: 1 µN m = {mm_per_un_m:.1f} mm (the largest torque the coils can '
                'make in each direction ⟂ n)</div>')
    return '<div style="font-size:12px;line-height:1.5">' + "".join(rows) + "</div>"
