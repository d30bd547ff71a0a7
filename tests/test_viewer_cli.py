"""``cocoa-db view``: bad input is a typed error naming the option; ``--screenshot`` writes the
browser's own render and leaves no browser behind (skipped without Chromium)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("viser", reason="the viewer needs viser (pip install 'cocoa-db[viewer]')")
pytest.importorskip("yourdfpy", reason="the viewer's robot needs yourdfpy (pip install 'cocoa-db[viewer]')")

from cocoa_db.cli.main import cli  # noqa: E402
from cocoa_db.query.viewer import find_chromium  # noqa: E402


@pytest.mark.parametrize("args, words", [
    (["--host", "0.0.0.0"], ["--host 0.0.0.0", "--allow-remote"]),
    (["--host", "my-laptop"], ["--host", "'my-laptop'"]),
    (["--camera", "1,2,3"], ["--camera", "'1,2,3'"]),
    (["--size", "big"], ["--size", "'big'"]),
    (["--size", "10x10"], ["--size", "64-4096"]),
    (["--hide", "robot,walls"], ["--hide", "'walls'", "reachability"]),
    (["--at", "1.5"], ["--at", "1.5"]),
    (["--navigate", "1,2"], ["--navigate", "'1,2'"]),
    (["--scene", "moon"], ["scene", "moon"]),
])
def test_bad_input_names_the_option(args, words):
    res = CliRunner().invoke(cli, ["view", *args])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    for w in words:
        assert w in res.output


@pytest.mark.skipif(find_chromium() is None, reason="no Chromium (Debian: apt-get install chromium)")
def test_screenshot_through_the_browser(tmp_path):
    from PIL import Image

    from cocoa_db.query.viewer.layers import COLORS

    out = tmp_path / "shelf.png"
    res = CliRunner().invoke(cli, ["view", "--scene", "shelf", "--screenshot", str(out), "--size", "320x240",
                                   "--camera", "2.2,-1.6,1.8:0.3,0.0,0.8"])
    assert res.exit_code == 0, res.output
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape == (240, 320, 3)
    # the shelf (furniture colour) and the robot (its grey-blue, lit) are in the picture
    furniture = np.linalg.norm(img - np.array(COLORS["furniture"]), axis=2) < 60
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    bluish_grey = (b > r + 12) & (b > g) & (b - r < 80)
    assert furniture.sum() > 500 and bluish_grey.sum() > 300
