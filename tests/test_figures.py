"""How a study's figure is written: the PNG cropped to its ink, the PDF to the same box, no layout left behind."""

import re

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image

from framework.output import PNG_DPI, Output, save_png


def _figure():
    fig, axes = plt.subplots(2, 1, figsize=(5, 4), layout="constrained")
    t = np.linspace(0.0, 6.0, 200)
    axes[0].plot(t, np.sin(t), label="sin")
    axes[1].semilogy(t, np.exp(-t) + 1e-3)
    axes[0].set_title("a title")
    axes[1].set_xlabel("time [s]")
    fig.legend(loc="outside lower center")
    return fig


def test_the_png_is_cropped_to_the_artists_box_and_the_pdf_to_the_same(tmp_path):
    """The ink's box, padded, is the box savefig's tight layout measures from the artists' extents, to within the
    glyphs' side bearings (a few pixels); the PDF's page is the PNG's box; the figure keeps no layout engine (the
    PDF would be drawn once more, unrendered, for it)."""
    reference = _figure()
    canvas = FigureCanvasAgg(reference)
    reference.set_dpi(PNG_DPI)
    canvas.draw()
    artists = reference.get_tightbbox(canvas.get_renderer()).padded(0.1)
    plt.close(reference)
    fig = _figure()
    box = save_png(fig, tmp_path / "f.png")
    assert fig.get_layout_engine() is None
    fig.savefig(tmp_path / "f.pdf", bbox_inches=box)
    plt.close(fig)
    for ours, theirs in zip(box.extents, artists.extents):
        assert abs(ours - theirs) * PNG_DPI <= 4, (box, artists)
    width, height = Image.open(tmp_path / "f.png").size
    assert abs(width - box.width * PNG_DPI) <= 1 and abs(height - box.height * PNG_DPI) <= 1
    page = re.search(rb"/MediaBox \[\s*0 0 ([\d.]+) ([\d.]+)\s*\]", (tmp_path / "f.pdf").read_bytes())
    assert np.allclose([float(page[1]), float(page[2])], [box.width * 72, box.height * 72], atol=0.01)


def test_a_figure_without_ink_near_its_edge_keeps_its_padding(tmp_path):
    """Every side of the PNG has the padding in the face colour, and ink just inside it (the crop follows the ink,
    it does not cut it)."""
    with Output(tmp_path / "out") as out:
        out.figure(_figure, "f")
    pixels = np.asarray(Image.open(tmp_path / "out" / "f.png").convert("RGB"), dtype=int)
    ink = np.abs(pixels - pixels[0, 0]).max(axis=2) > 0
    pad = int(0.1 * PNG_DPI)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    margins = [rows[0], cols[0], ink.shape[0] - 1 - rows[-1], ink.shape[1] - 1 - cols[-1]]
    assert all(abs(m - pad) <= 1 for m in margins), margins
