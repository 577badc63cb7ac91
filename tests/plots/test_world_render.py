"""World pictures: a real, non-trivial image per family, without pyplot state."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ucmesl_cli.config import FAMILIES, load_config
from ucmesl_cli.plots.world import render_world
from ucmesl_cli.sim.draw import draw_world
from ucmesl_cli.sim.generate import generate_world


@pytest.fixture(scope="module")
def cfg():
    return load_config("paper")


@pytest.mark.parametrize("family", FAMILIES)
def test_render_world_writes_a_colourful_png(tmp_path, cfg, family):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    world = generate_world(family, 3, cfg)
    out = render_world(world, tmp_path / f"{family}.png", dpi=80)
    assert out == tmp_path / f"{family}.png" and out.stat().st_size > 20_000
    img = mpimg.imread(out)
    h, w = img.shape[:2]
    assert h > 200 and w > 400
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50
    # Victim magenta and wall grey both present.
    assert (np.abs(colours.astype(int) - [0xe0, 0x11, 0x9d]).sum(axis=1) < 30).any()
    assert (np.abs(colours.astype(int) - [0x4a, 0x4a, 0x4a]).sum(axis=1) < 12).any()
    assert plt.get_fignums() == before


def test_draw_world_into_given_axes_titles_family_seed_and_counts(cfg):
    world = generate_world("urban", 5, cfg)
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_world(ax, world)
    title = ax.get_title()
    assert "urban" in title and "seed 5" in title and f"{world.n_victims} victims" in title
    assert ax.get_xlim() == (0.0, world.size[0]) and ax.get_aspect() == 1.0
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "victim" in labels and "start pose" in labels
    if world.dynamic:
        assert "dynamic obstacle (t=0, swept)" in labels


def test_render_world_other_formats(tmp_path, cfg):
    out = render_world(generate_world("flood", 1, cfg), tmp_path / "flood.svg")
    assert out.read_text(encoding="utf-8").lstrip().startswith("<?xml")


def test_draw_world_marks_each_distractor_with_a_legend_entry_per_modality(cfg):
    world = generate_world("urban", 5, cfg)
    assert len(world.distractors)
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_world(ax, world)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    mods = set(world.distractors[:, 2].astype(int).tolist())
    names = {0: "thermal", 1: "acoustic", 2: "visual", 3: "CO2"}
    for m, name in names.items():
        assert any(f"({name} distractor)" in lab for lab in labels) == (m in mods)
    # Every distractor is drawn at its own position.
    drawn = np.vstack([c.get_offsets() for c in ax.collections
                       if c.get_facecolor().shape[0] and np.allclose(
                           c.get_facecolor()[0][:3], [0x17 / 255, 0xbe / 255, 0xcf / 255])])
    assert sorted(map(tuple, np.round(drawn, 6))) == sorted(
        map(tuple, np.round(world.distractors[:, :2], 6)))
