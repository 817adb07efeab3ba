"""Render the procedural synthetic faces: the mean face (front, 3/4) and identities x expressions.

Usage::

    python examples/synth_preview.py [out.png] [--small]

Writes ``out/examples/synthetic_faces.png`` by default (off-screen pyvista, no display needed);
the README's picture is made with ``python examples/synth_preview.py docs/images/synthetic_faces.png``.
``--small`` uses a coarse template (a quick smoke test).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def render(out_png: Path, template_vertices: int = 11_510, size: int = 230) -> Path:
    import pyvista as pv
    from PIL import Image

    from femtools.atomic import atomic_path
    from femtools.synth.expressions import EXPRESSION_NAMES, ExpressionRig
    from femtools.synth.identity import identity_surface, sample_identities
    from femtools.synth.template import build_template

    pv.OFF_SCREEN = True
    T = build_template(template_vertices)
    F = T.triangles()
    faces = np.column_stack([np.full(len(F), 3), F]).ravel()
    Z = sample_identities(np.random.default_rng(3), 3)
    V0 = np.stack([identity_surface(T.theta, T.phi, None)] + [identity_surface(T.theta, T.phi, z) for z in Z])
    shown = ["neutral", "jaw_open", "smile_L", "pucker", "eye_blink_R", "brow_inner_up_L"]
    posed = ExpressionRig(T).apply(V0, [EXPRESSION_NAMES.index(n) for n in shown])

    cols = len(shown)
    pl = pv.Plotter(off_screen=True, shape=(4, cols), window_size=(size * cols, size * 4), border=False)
    pl.set_background("white")
    for r in range(4):
        for c in range(cols):
            pl.subplot(r, c)
            if r == 0:
                if c >= 2:
                    continue
                V, az, label = V0[0], (0.0 if c == 0 else 35.0), ("mean face, front" if c == 0 else "mean face, 3/4")
            else:
                V, az, label = posed[r, c], 25.0, f"id {r}: {shown[c]}"
            mesh = pv.PolyData(V.astype(np.float64), faces)
            pl.add_mesh(mesh, color=(0.87, 0.72, 0.62), smooth_shading=True, specular=0.15)
            pl.camera_position = [(0.0, -25.0, 620.0), (0.0, -25.0, 0.0), (0.0, 1.0, 0.0)]
            pl.camera.azimuth = az
            pl.add_text(label, font_size=7, color="black")
    img = pl.screenshot(return_img=True)
    pl.close()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_png) as tmp:
        Image.fromarray(img).convert("P", palette=Image.ADAPTIVE, colors=128).save(tmp, format="PNG", optimize=True)
    return out_png


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    small = "--small" in sys.argv
    out = Path(args[0]) if args else Path("out/examples/synthetic_faces.png")  # never a tracked file by default
    p = render(out, 3000 if small else 11_510, 150 if small else 230)
    print(f"wrote {p} ({p.stat().st_size / 1024:.0f} KB)")
