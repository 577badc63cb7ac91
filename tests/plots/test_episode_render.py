"""``render episode`` with any policy (picture and GIF) and Figure 1 (``render skill-usage``)."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from tests.plots.figure_checks import FigureRecorder, axes_with_data, check_png
from tests.storage.skill_archives import write_skill_archive
from ucmesl_cli.cli.main import main
from ucmesl_cli.cli.render import _run_policy
from ucmesl_cli.config import load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.plots import episode as episode_plot
from ucmesl_cli.plots import skill_usage
from ucmesl_cli.plots.animation import render_animation


@pytest.fixture(scope="module")
def rule_episode(tmp_path_factory):
    """One smoke episode of the rule selector over a fixture archive, recorded."""
    d = tmp_path_factory.mktemp("episode")
    archive = write_skill_archive(d / "skills.h5")["path"]
    cfg = load_config("smoke")
    world, result, controller, label = _run_policy(
        "rule", family="rubble", seed=0, degradation="low", cfg=cfg, archive=archive,
        cell=None, single=None, ppo=None, sac=None)
    return {"archive": archive, "cfg": cfg, "world": world, "result": result,
            "controller": controller, "label": label}


def test_regions_and_shares():
    desc = np.array([[0.1, 0.9, 0], [0.1, 0.1, 0], [0.9, 0.5, 0], [0.1, 0.9, 0]])
    region = skill_usage.behaviour_regions(desc, np.array([0, 0, 0, 0.8]), h_crit=0.75)
    assert region.tolist() == [0, 1, 2, 3]
    shares = skill_usage.region_shares(region, 1)
    assert shares.shape == (4, 4) and np.allclose(shares.sum(axis=0), 1)
    assert shares[:, 0].tolist() == [1, 0, 0, 0]


def test_episode_picture_names_policy_level_and_end(rule_episode, tmp_path, monkeypatch):
    rec = FigureRecorder(monkeypatch, episode_plot)
    out = episode_plot.render_episode(rule_episode["world"], rule_episode["result"],
                                      tmp_path / "ep.png", level="low",
                                      policy=rule_episode["label"])
    check_png(out, min_width=3000, dpi=200)
    fig = rec.figures[0]
    title = fig.texts[0].get_text() if fig.texts else fig._suptitle.get_text()
    assert "UC-MESL (rule)" in title and "degradation low" in title
    assert "TTFV" in title and "ended:" in title
    assert len(axes_with_data(fig)) >= 5


def test_episode_gif_has_frames_and_the_running_skill(rule_episode, tmp_path):
    out = render_animation(rule_episode["world"], rule_episode["result"],
                           tmp_path / "ep.gif", frames=6,
                           skill_trace=rule_episode["controller"].trace(), title="t")
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 6
        assert im.size[0] >= 800 and im.size[1] >= 300
        im.seek(5)
        last = np.asarray(im.convert("RGB"), dtype=np.int32)
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=np.int32)
    assert (last != first).any()  # the robot, gauges and progress bar move
    assert (np.any(last < 235, axis=2)).mean() > 0.02


def test_skill_usage_figure(rule_episode, tmp_path, monkeypatch):
    rec = FigureRecorder(monkeypatch, skill_usage)
    cfg = rule_episode["cfg"]
    out = skill_usage.render_skill_usage(rule_episode["controller"].trace(),
                                         tmp_path / "fig1.png", h_crit=cfg.selector.h_crit,
                                         confirmations=[2.0], window_s=1.0)
    check_png(out, min_width=2000)
    top, mid, bottom = rec.figures[0].axes[:3]
    assert top.collections  # the stacked areas
    assert [ln.get_label() for ln in mid.lines][:2] == [r"$v_t^{max}$", r"$\bar H_{global}$"]
    assert any(ln.get_ydata()[0] == pytest.approx(cfg.selector.h_crit)
               for ln in bottom.lines)  # the h_crit line
    assert any(ln.get_xdata()[0] == 2.0 for ln in mid.lines)  # the confirmation


def test_render_episode_refuses_bad_requests(rule_episode, tmp_path, capsys):
    a = str(rule_episode["archive"])
    assert main(["render", "episode", "--preset", "smoke", "--policy", "magic",
                 "-o", str(tmp_path / "e.png")]) == 1
    assert "unknown --policy 'magic'" in capsys.readouterr().err
    assert main(["render", "episode", "--preset", "smoke", "--policy", "rule", "--archive", a,
                 "-o", str(tmp_path / "e.avi")]) == 1
    assert ".gif" in capsys.readouterr().err
    assert main(["render", "skill-usage", "--preset", "smoke", "--policy", "best-elite",
                 "--archive", a, "-o", str(tmp_path / "f.png")]) == 1
    assert "rule or learned" in capsys.readouterr().err


@pytest.mark.slow
def test_render_episode_cli_gif(rule_episode, tmp_path, capsys):
    out = tmp_path / "ep.gif"
    assert main(["render", "episode", "--preset", "smoke", "--policy", "rule", "--archive",
                 str(rule_episode["archive"]), "--frames", "4", "-o", str(out)]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 4


def _ffmpeg() -> str | None:
    """An ffmpeg binary: the one on PATH, else the one the imageio-ffmpeg test dependency
    ships (None: neither)."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg.get_ffmpeg_exe()


@pytest.fixture
def ffmpeg_on_path(tmp_path, monkeypatch):
    """PATH holding only a folder with `ffmpeg` in it."""
    exe = _ffmpeg()
    if exe is None:
        pytest.skip("no ffmpeg binary (install ffmpeg or the imageio-ffmpeg test dependency)")
    folder = tmp_path / "bin"
    folder.mkdir()
    (folder / "ffmpeg").symlink_to(exe)
    monkeypatch.setenv("PATH", str(folder))
    return folder / "ffmpeg"


def test_episode_mp4_with_ffmpeg_on_path(rule_episode, tmp_path, ffmpeg_on_path):
    out = render_animation(rule_episode["world"], rule_episode["result"], tmp_path / "ep.mp4",
                           frames=6, skill_trace=rule_episode["controller"].trace(), title="t")
    data = out.read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 5000  # an MP4 container
    assert not list(tmp_path.glob(".ep.*"))  # no temporary file left
    probe = subprocess.run([str(ffmpeg_on_path), "-v", "error", "-i", str(out), "-map", "0:v:0",
                            "-f", "framemd5", "-"], capture_output=True, text=True,
                           timeout=120, check=True)
    frames = [ln for ln in probe.stdout.splitlines() if ln and not ln.startswith("#")]
    assert len(frames) == 6
    assert len({ln.split(",")[-1] for ln in frames}) > 1  # the frames differ


def test_episode_mp4_without_ffmpeg_is_a_one_line_error(rule_episode, tmp_path, monkeypatch,
                                                         capsys):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))  # ffmpeg hidden
    out = tmp_path / "ep.mp4"
    assert main(["render", "episode", "--preset", "smoke", "--policy", "rule", "--archive",
                 str(rule_episode["archive"]), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert "ffmpeg" in err and "PATH" in err and ".gif" in err
    assert not out.exists() and not list(tmp_path.glob(".ep.*"))
    with pytest.raises(UcmeslError, match="ffmpeg"):
        render_animation(rule_episode["world"], rule_episode["result"], out, frames=2)
    assert not out.exists()


@pytest.mark.slow
def test_render_episode_cli_mp4(rule_episode, tmp_path, ffmpeg_on_path, capsys):
    out = tmp_path / "ep.mp4"
    assert main(["render", "episode", "--preset", "smoke", "--policy", "rule", "--archive",
                 str(rule_episode["archive"]), "--frames", "4", "-o", str(out)]) == 0
    assert out.read_bytes()[4:8] == b"ftyp"
