"""python -m cpsmc.animate: a playable GIF from a run's log, for any plant."""

import pytest
from PIL import Image

import cpsmc
from cpsmc import animate


@pytest.mark.parametrize("plant", ["ode", "pymunk"])
def test_animation_of_a_run_is_a_playable_gif(tmp_path, plant, capsys):
    # The run's log as the CLI writes it (cpsmc.api.Result.save writes the same
    # run.mcap), then the animate command's main, in this process.
    run = cpsmc.run("lqr", duration=1.2, overrides=[f"plant={plant}"]).save(tmp_path / "run")
    out = tmp_path / "anim.gif"
    assert animate.main([str(run), "-o", str(out), "--fps", "10"]) == 0
    assert "13 frames" in capsys.readouterr().out  # 0 to 1.2 s at 10 frames per simulated second
    with Image.open(out) as gif:
        assert gif.n_frames == 13 and gif.size[0] >= 320 and gif.size[1] >= 160
        gif.seek(12)
        assert gif.getbbox() is not None
    assert out.stat().st_size > 5_000
    assert not list(tmp_path.glob("*.partial*"))


def test_animation_bad_input_is_one_line(tmp_path, capsys):
    for args, key in (([str(tmp_path / "nowhere")], "no run.mcap"), ([str(tmp_path)], "no run.mcap")):
        assert animate.main(args) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.strip().splitlines()) == 1
