"""Benchmark: what an animation of a run costs (python -m cpsmc.animate).

A 4 s run of LQR on each plant, animated to a GIF at 25 frames per second
(101 frames), best of 3, with cpsmc's GIF writer and, as the baseline
measured in the same run, the same writer drawing every frame once more
before it takes it (what it did before it drew only a stale figure).
Prints seconds per animation, figure draws per frame and the ratio; the two
GIFs must be byte-identical.

    python benchmarks/bench_animate.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cpsmc
from cpsmc.tools import animate


class CountingGifWriter(animate.StreamingGifWriter):
    """cpsmc's GIF writer, counting the figure's draws."""

    draws = 0

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi)
        fig.canvas.mpl_connect("draw_event", self._count)

    def _count(self, event) -> None:
        type(self).draws += 1


class RedrawingGifWriter(CountingGifWriter):
    """The baseline: the figure drawn again for every frame it takes."""

    draws = 0

    def grab_frame(self, **savefig_kwargs):
        self.fig.canvas.draw()
        super().grab_frame(**savefig_kwargs)


def timed(run: Path, out: Path, writer_class) -> tuple[float, float]:
    """(best seconds of 3, figure draws per frame) of animating ``run`` to ``out``
    with ``writer_class`` as cpsmc.tools.animate's GIF writer."""
    best, per_frame = float("inf"), 0.0
    original = animate.StreamingGifWriter
    for _ in range(3):
        writer_class.draws = 0
        animate.StreamingGifWriter = writer_class  # (cpsmc's own module, in this script's process)
        try:
            t = time.perf_counter()
            _, frames = animate.animate(run, out, fps=25.0)
            best = min(best, time.perf_counter() - t)
        finally:
            animate.StreamingGifWriter = original
        per_frame = writer_class.draws / frames
    return best, per_frame


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for plant in ("ode", "pymunk"):
            run = cpsmc.run("lqr", duration=4.0, overrides=[f"plant={plant}"]).save(Path(tmp) / plant)
            base, base_draws = timed(run, Path(tmp) / f"{plant}-base.gif", RedrawingGifWriter)
            ours, our_draws = timed(run, Path(tmp) / f"{plant}.gif", CountingGifWriter)
            same = (Path(tmp) / f"{plant}.gif").read_bytes() == (Path(tmp) / f"{plant}-base.gif").read_bytes()
            print(f"{plant:6s} 101 frames: {ours:.2f} s, {our_draws:.0f} draw per frame; baseline {base:.2f} s, "
                  f"{base_draws:.0f} draws per frame; {base / ours:.2f}x faster; GIFs byte-identical: {same}")


if __name__ == "__main__":
    main()
