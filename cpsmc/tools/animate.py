"""Turn a run's ``run.mcap`` into a GIF or MP4 of the cart and pendulum, with
θ and u traces beside it, for any plant.

    python -m cpsmc.animate RUN_DIR_OR_MCAP [-o out.gif|out.mp4] [--fps 25]
                            [--speed 1.0] [--start S] [--end S]

The geometry (pendulum length, wheel radius...) comes from the resolved config
stored in the log's metadata, so the file alone is enough. GIF needs only
Pillow (a matplotlib dependency); MP4 needs an ``ffmpeg`` on PATH and says so
in one line if there is none. Frames are taken from the log at ``fps`` × the
playback ``speed`` (``fps`` at most 100, at most 30,000 frames) and streamed
to the file as they are drawn; the traces show the whole run with a cursor.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path
from typing import Optional

import matplotlib
import numpy as np
import yaml

from cpsmc.common.errors import refuse_output

matplotlib.use("Agg")
from matplotlib import animation  # noqa: E402  (after choosing the non-interactive backend)

from cpsmc.analysis.cartart import CartArtist
from cpsmc.analysis.report import load_trajectory


MAX_FPS = 100.0       # a GIF's frame delay is counted in hundredths of a second
MAX_FRAMES = 30_000   # 20 minutes at 25 fps; more is a mistake, not an animation


class AnimationError(ValueError):
    """A bad argument or an unreadable log; one line for the user."""


class StreamingGifWriter(animation.AbstractMovieWriter):
    """Writes an animated GIF frame by frame as matplotlib draws them: each
    frame is quantised, encoded and appended to the file at once, so memory
    stays one frame whatever the length (matplotlib's PillowWriter keeps every
    frame until the end: 2.1 GB for a 60 s run). Every frame carries its own
    colour table when it differs from the first one's."""

    def __init__(self, fps: float):
        super().__init__(fps=fps)
        self.frames = 0
        self.file = None

    def setup(self, fig, outfile, dpi=None):
        super().setup(fig, outfile, dpi)
        self.file = open(outfile, "wb")
        self._global_table = None

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image

        # matplotlib's Animation.save has drawn the frame already (draw_idle draws at once on the
        # Agg canvas); a figure changed since, or never drawn, is stale and drawn here.
        if self.fig.stale:
            self.fig.canvas.draw()
        rgba = np.asarray(self.fig.canvas.buffer_rgba())
        frame = Image.fromarray(rgba[:, :, :3]).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        self.write_frame(frame)

    def write_frame(self, frame) -> None:
        """Append one palette image ("P" mode) to the file."""
        import io

        buf = io.BytesIO()
        frame.save(buf, format="GIF", optimize=False)
        data = buf.getvalue()
        table, blocks = _split_gif(data)
        if self._global_table is None:  # header, screen descriptor, colour table, loop forever
            self._global_table = table
            self.file.write(b"GIF89a" + data[6:13] + table)  # 89a: delays and looping need it
            self.file.write(b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00")
        delay = max(1, int(round(100.0 / self.fps)))
        self.file.write(b"\x21\xf9\x04\x00" + delay.to_bytes(2, "little") + b"\x00\x00")
        descriptor, image = blocks[:10], blocks[10:]
        if table != self._global_table:  # this frame's own colours, as a local table
            size_bits = data[10] & 0x07  # keep the interlace flag (0x40) of Pillow's frame
            descriptor = descriptor[:9] + bytes([(descriptor[9] & 0x78) | 0x80 | size_bits])
            image = table + image
        self.file.write(descriptor + image)
        self.file.flush()
        self.frames += 1

    def finish(self):
        if self.file is not None and not self.file.closed:
            self.file.write(b"\x3b")
            self.file.close()


def _split_gif(data: bytes) -> tuple[bytes, bytes]:
    """(global colour table, image descriptor + image data) of a one-frame GIF."""
    packed = data[10]
    table_len = 3 * 2 ** ((packed & 0x07) + 1) if packed & 0x80 else 0
    table = data[13:13 + table_len]
    pos = 13 + table_len
    while data[pos] == 0x21:  # skip extensions: label, then sub-blocks
        pos += 2
        while data[pos]:
            pos += data[pos] + 1
        pos += 1
    if data[pos] != 0x2C:
        raise AnimationError("internal: unexpected GIF block from Pillow")
    end = data.rindex(b"\x3b")
    return table, data[pos:end]


def read_run(path: Path) -> tuple[dict, dict, Path]:
    """(trajectory series, resolved config, mcap path) of a run directory or mcap file."""
    from mcap.reader import make_reader

    mcap_path = path / "run.mcap" if path.is_dir() else path
    if not mcap_path.is_file():
        raise AnimationError(f"no run.mcap at {path}")
    cfg: dict = {}
    try:
        with open(mcap_path, "rb") as f:
            for meta in make_reader(f).iter_metadata():
                if meta.name == "cpsmc":
                    cfg = yaml.safe_load(meta.metadata.get("config", "")) or {}
    except Exception:  # an unfinalised log: geometry falls back to the defaults
        cfg = {}
    traj = load_trajectory(mcap_path)
    if not traj or "state.t" not in traj:
        raise AnimationError(f"{mcap_path}: no /cartpole/state messages to animate")
    return traj, cfg, mcap_path


def animate(path: str | Path, out: Optional[str | Path] = None, fps: float = 25.0,
            speed: float = 1.0, start: float = 0.0, end: Optional[float] = None,
            dpi: int = 80) -> tuple[Path, int]:
    """Write the animation; returns (output path, number of frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    if not (0 < fps <= MAX_FPS):
        raise AnimationError(f"--fps: must be > 0 and at most {MAX_FPS:g} (a GIF counts frame delays in "
                             f"hundredths of a second), got {fps}")
    if not (speed > 0 and math.isfinite(speed)):
        raise AnimationError(f"--speed: must be > 0, got {speed}")
    path = Path(path)
    traj, cfg, mcap_path = read_run(path)
    out = Path(out) if out else mcap_path.with_suffix(".gif")
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise AnimationError(f"-o: must end in .gif or .mp4, got {out.name}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise AnimationError("-o: MP4 needs ffmpeg on PATH (none found); write a .gif instead")

    t = traj["state.t"]
    theta, y = traj["state.theta"], traj["state.y"]
    end = float(t[-1]) if end is None else min(float(end), float(t[-1]))
    if not start < end:
        raise AnimationError(f"--start/--end: empty interval [{start}, {end}] s (run is {t[-1]:.3g} s)")
    n_frames = int((end - start) * fps / speed + 1e-9) + 1
    if n_frames > MAX_FRAMES:
        raise AnimationError(f"--fps/--speed: {n_frames} frames is more than {MAX_FRAMES}; lower --fps, raise "
                             "--speed or animate a part with --start/--end")
    frame_times = np.arange(start, end + 1e-12, speed / fps)
    idx = np.clip(np.searchsorted(t, frame_times), 0, len(t) - 1)

    plant = cfg.get("plant", {})
    l = float(plant.get("rod_length", plant.get("l", 0.45)))
    r = float(plant.get("wheel_radius", 0.04))
    wheelbase = float(plant.get("wheelbase", 0.3))
    body_h = float(plant.get("chassis_height", 0.06))
    # The printed model hangs its pendulum (docs/paper.md §1): draw it hanging.
    up = -1.0 if plant.get("model") == "paper" else 1.0

    u_t = traj.get("control.t", t)
    u = traj.get("control.u_avg", traj.get("control.u", np.zeros_like(u_t)))

    fig = plt.figure(figsize=(9, 4.5), dpi=dpi)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.3, 1))
    ax_cart = fig.add_subplot(grid[:, 0])
    ax_theta = fig.add_subplot(grid[0, 1])
    ax_u = fig.add_subplot(grid[1, 1], sharex=ax_theta)
    ax_cart.axhline(0.0, color="0.3", lw=1)
    ax_cart.set_xlabel("y (m)")
    title = f"{cfg.get('controller', {}).get('name', '?')} / {cfg.get('scenario', {}).get('name', '?')}" \
            f" [{plant.get('backend', '?')} {plant.get('model', '?')}]"
    ax_cart.set_title(title, fontsize=10)
    cart = CartArtist(ax_cart, l, r, wheelbase, body_h, up)
    span = max(1.0, 1.2 * float(np.nanmax(np.abs(y[idx]))) + l + cart.width)
    ax_cart.set_xlim(-span, span)
    ax_cart.set_ylim(min(-0.05, cart.pivot_h - l - 0.1) if up < 0 else -0.05, cart.pivot_h + l + 0.1)
    ax_cart.set_aspect("equal")
    clock = ax_cart.text(0.02, 0.95, "", transform=ax_cart.transAxes, va="top")

    ax_theta.plot(t, theta, lw=0.8)
    ax_theta.set_ylabel("θ (rad)")
    ax_u.plot(u_t, u, lw=0.8, color="tab:green")
    ax_u.set_ylabel("u (N)")
    ax_u.set_xlabel("t (s)")
    for ax in (ax_theta, ax_u):
        ax.grid(True, alpha=0.3)
    cursors = [ax.axvline(start, color="k", lw=0.8) for ax in (ax_theta, ax_u)]
    fig.tight_layout()

    def draw(i: int):
        k = idx[i]
        drawn = cart.draw(float(y[k]), float(theta[k]))
        clock.set_text(f"t = {t[k]:.2f} s")
        for c in cursors:
            c.set_xdata([t[k], t[k]])
        return [*drawn, clock, *cursors]

    anim = animation.FuncAnimation(fig, draw, frames=len(frame_times), blit=False)
    # Both stream: frames go to the file (GIF) or to ffmpeg's pipe (MP4) as they are drawn.
    writer = StreamingGifWriter(fps) if suffix == ".gif" else animation.FFMpegWriter(fps=fps)
    tmp = out.with_name(out.stem + ".partial" + out.suffix)
    try:
        anim.save(str(tmp), writer=writer, progress_callback=_progress(len(frame_times)))
        tmp.replace(out)  # never leave a half-written animation under the final name
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return out, len(frame_times)


def _progress(total: int):
    def report(i: int, n: int) -> None:
        if sys.stderr.isatty() and (i % 10 == 0 or i == total - 1):
            print(f"\rframe {i + 1}/{total}", end="" if i < total - 1 else "\n", file=sys.stderr)
    return report


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cpsmc.animate", description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run directory (with run.mcap) or an .mcap file")
    parser.add_argument("-o", "--out", help="output .gif or .mp4 (default: beside the log, .gif)")
    parser.add_argument("--fps", type=float, default=25.0, help="frames per second (default 25)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1 = real time)")
    parser.add_argument("--start", type=float, default=0.0, help="first simulated second")
    parser.add_argument("--end", type=float, default=None, help="last simulated second")
    args = parser.parse_args(argv)
    if args.out is not None:
        refuse_output("-o", args.out, "file")  # (a file in a directory that exists: no chain of parents made)
    try:
        out, frames = animate(args.run, args.out, args.fps, args.speed, args.start, args.end)
    except (AnimationError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"animation: {frames} frames -> {out}")
    return 0
