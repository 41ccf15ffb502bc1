"""python -m cpsmc.animate: a playable GIF from a run's log, for any plant."""

import pytest
from PIL import Image

from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.tools import animate
import cpsmc


@pytest.mark.parametrize("plant", ["ode", "pymunk"])
def test_animation_of_a_run_is_a_playable_gif(tmp_path, plant, capsys, monkeypatch):
    # The run's log as the CLI writes it (cpsmc.app.api.Result.save writes the same
    # run.mcap), then the animate command's main, in this process.
    run = cpsmc.run("lqr", duration=1.2, overrides=[f"plant={plant}"]).save(tmp_path / "run")
    out = tmp_path / "anim.gif"
    draws = []

    class CountingGifWriter(animate.StreamingGifWriter):  # the command's writer, counting the figure's draws
        def setup(self, fig, outfile, dpi=None):
            super().setup(fig, outfile, dpi)
            fig.canvas.mpl_connect("draw_event", draws.append)

    monkeypatch.setattr(animate, "StreamingGifWriter", CountingGifWriter)
    assert animate.main([str(run), "-o", str(out), "--fps", "10"]) == 0
    assert "13 frames" in capsys.readouterr().out  # 0 to 1.2 s at 10 frames per simulated second
    assert len(draws) == 13  # each frame drawn once
    with Image.open(out) as gif:
        assert gif.n_frames == 13 and gif.size[0] >= 320 and gif.size[1] >= 160
        first = gif.convert("RGB").tobytes()
        gif.seek(12)
        assert gif.getbbox() is not None
        assert gif.convert("RGB").tobytes() != first  # the last frame is its own (cart, clock, cursor)
    assert out.stat().st_size > 5_000
    assert not list(tmp_path.glob("*.partial*"))


def test_animation_bad_input_is_one_line(tmp_path, capsys):
    for args, key in (([str(tmp_path / "nowhere")], "no run.mcap"), ([str(tmp_path)], "no run.mcap")):
        assert animate.main(args) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.strip().splitlines()) == 1


def test_frames_stream_to_the_file_and_decode_back(tmp_path):
    from PIL import Image

    from cpsmc.tools.animate import StreamingGifWriter

    writer = StreamingGifWriter(fps=20)
    writer.file, writer._global_table = open(tmp_path / "s.gif", "wb"), None
    sizes = []
    colors = [(255, 0, 0), (0, 128, 255), (20, 200, 20)]
    for i in range(6):
        frame = Image.new("RGB", (64, 48), colors[i % 3]).quantize(colors=4)
        writer.write_frame(frame)
        sizes.append((tmp_path / "s.gif").stat().st_size)
    writer.finish()
    assert all(b > a for a, b in zip(sizes, sizes[1:]))  # each frame is on disk as it comes
    with Image.open(tmp_path / "s.gif") as gif:
        assert gif.n_frames == 6 and gif.info["duration"] == 50 and gif.info["loop"] == 0
        for i in range(6):
            gif.seek(i)
            assert gif.convert("RGB").getpixel((10, 10)) == colors[i % 3]


def test_absurd_frame_rates_and_counts_are_refused_at_once(tmp_path, capsys):
    run = cpsmc.run("lqr", duration=0.5).save(tmp_path / "run")
    assert animate.main([str(run), "--fps", "1e9"]) == 2
    assert "--fps: must be > 0 and at most 100" in capsys.readouterr().err
    assert animate.main([str(run), "--fps", "100", "--speed", "1e-6"]) == 2
    assert "frames is more than" in capsys.readouterr().err
    assert not list(tmp_path.rglob("*.gif"))


def test_a_damaged_log_still_animates_and_recovers_with_what_was_lost(tmp_path, capsys):
    from mcap.reader import make_reader

    from cpsmc.io.recover import main as recover_main
    from cpsmc.analysis.report import report

    from cpsmc.app.runner import open_recorder

    run = tmp_path / "run"  # written segment by segment, as the command line writes it
    run.mkdir()
    exp = build(compose(["controller=asta", "duration=3"]))
    recorder = open_recorder(exp, run / "run.mcap", [], "x: 1\n")
    recorder.close(exp.run(sink=recorder.write_rows).metrics)
    data = bytearray((run / "run.mcap").read_bytes())
    with open(run / "run.mcap", "rb") as f:
        first_chunk = make_reader(f).get_summary().chunk_indexes[0]
    at = first_chunk.chunk_start_offset + 200  # inside the first chunk's compressed data
    data[at:at + 400] = bytes(b ^ 0x5A for b in data[at:at + 400])
    (run / "run.mcap").write_bytes(bytes(data))
    out_dir = tmp_path / "recovered"
    out_dir.mkdir()
    assert recover_main([str(run), "-o", str(out_dir)]) == 0  # -o an existing directory: the file goes in it
    said = capsys.readouterr().out
    assert "1 damaged chunk(s) skipped" in said and "messages lost" in said and "complete" not in said
    fixed = out_dir / "run.recovered.mcap"
    with open(fixed, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count > 0
    assert not list(tmp_path.rglob("*.partial"))
    assert animate.main([str(run), "-o", str(tmp_path / "a.gif"), "--fps", "5"]) == 0
    # A sweep whose job left garbage for metrics.json: a row, not a traceback.
    sweep = tmp_path / "sweep"
    job = sweep / "0_job"
    job.mkdir(parents=True)
    (job / "metrics.json").write_text("{garbage")
    out = report(sweep)
    assert out["jobs"] == 1 and "unreadable" in (sweep / "table.csv").read_text()
