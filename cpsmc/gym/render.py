"""Rendering of the cpsmc environments: ``render_mode="rgb_array"`` frames of
the cart on its track, drawn as cpsmc's animations draw it."""

from __future__ import annotations

from typing import Optional

import numpy as np

from cpsmc.gym.lanes import CartPoleLanes


def check_render_mode(render_mode: Optional[str], metadata: dict) -> Optional[str]:
    """``render_mode`` if the environment's ``metadata`` lists it (or None); else one line."""
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ValueError(f"render_mode: one of {[None, *metadata['render_modes']]}, got {render_mode!r}")
    return render_mode


class Frames:
    """``render_mode="rgb_array"``: the cart drawn as cpsmc's animations draw
    it (:class:`cpsmc.analysis.cartart.CartArtist`), on its track of ±y_limit,
    as (height, width, 3) uint8 frames. A figure of its own (Agg, no pyplot),
    made on the first frame."""

    SIZE_IN, DPI = (6.0, 2.5), 100  # 600 × 250 pixels

    def __init__(self, lanes: CartPoleLanes):
        self.lanes = lanes
        self._fig = None

    def _make(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from cpsmc.analysis.cartart import CartArtist

        lanes = self.lanes
        l = lanes.design.params.l
        self._fig = fig = Figure(figsize=self.SIZE_IN, dpi=self.DPI)
        FigureCanvasAgg(fig)
        box = (0.01, 0.12, 0.98, 0.86)
        ax = fig.add_axes(box)
        span = lanes.y_limit + 0.3
        # Metres alike both ways, the frame filled: the height the box's shape gives,
        # about the pivot (room for the pendulum up or down).
        height = 2 * span * (box[3] * self.SIZE_IN[1]) / (box[2] * self.SIZE_IN[0])
        ax.axhline(0.0, color="0.3", lw=1)
        for edge in (-lanes.y_limit, lanes.y_limit):
            ax.axvline(edge, color="0.6", lw=1, ls="--")
        ax.set_yticks([])
        self._cart = CartArtist(ax, l)
        ax.set_xlim(-span, span)
        ax.set_ylim(self._cart.pivot_h - height / 2, self._cart.pivot_h + height / 2)
        self._clock = ax.text(0.01, 0.97, "", transform=ax.transAxes, va="top", fontsize=8)

    def frame(self, lane: int) -> np.ndarray:
        if self._fig is None:
            self._make()
        lanes = self.lanes
        self._cart.draw(float(lanes.X[lane, 2]), float(lanes.X[lane, 0]))
        self._clock.set_text(f"t = {lanes.K[lane] * lanes.dt:.2f} s")
        self._fig.canvas.draw()
        return np.asarray(self._fig.canvas.buffer_rgba())[:, :, :3].copy()
