"""The cart-pole as a drawing: one artist for every picture of the cart
(a run's animation, :mod:`cpsmc.tools.animate`; the Gymnasium environment's
frames, :mod:`cpsmc.gym`). matplotlib is imported only when one is made."""

from __future__ import annotations

import math


class CartArtist:
    """The cart (body and two wheels) and its pendulum on a matplotlib axes, in
    metres: what a run's animation and the Gymnasium environment's frames draw.
    ``l`` rod length, ``r`` wheel radius, ``body_h`` chassis height (m); ``up``
    +1 draws θ = 0 upright, -1 hanging (the printed model)."""

    def __init__(self, ax, l: float, r: float = 0.04, wheelbase: float = 0.3, body_h: float = 0.06,
                 up: float = 1.0):
        from matplotlib.patches import Circle, Rectangle

        self.l, self.r, self.wheelbase, self.up = l, r, wheelbase, up
        self.width, self.pivot_h = wheelbase + 2 * r, r + body_h
        self.body = Rectangle((0, r), self.width, body_h, fc="tab:blue", ec="k")
        self.wheels = [Circle((0, r), r, fc="0.2") for _ in range(2)]
        ax.add_patch(self.body)
        for w in self.wheels:
            ax.add_patch(w)
        (self.rod,) = ax.plot([], [], lw=3, color="tab:red", solid_capstyle="round")
        (self.bob,) = ax.plot([], [], "o", color="tab:red", ms=8)

    def draw(self, y: float, theta: float) -> list:
        """Move it to cart position ``y`` (m) and angle ``theta`` (rad); the artists moved."""
        self.body.set_x(y - self.width / 2)
        for w, side in zip(self.wheels, (+1, -1)):
            w.center = (y + side * self.wheelbase / 2, self.r)
        tip = (y + self.l * math.sin(theta), self.pivot_h + self.up * self.l * math.cos(theta))
        self.rod.set_data([y, tip[0]], [self.pivot_h, tip[1]])
        self.bob.set_data([tip[0]], [tip[1]])
        return [self.body, *self.wheels, self.rod, self.bob]
