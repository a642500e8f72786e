"""Tests of the DAVS commands (``davs plot-davs``, ``davs bench davs``) and the picture."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from davs.cli import main
from davs.geometry import build_davs, example_ring

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(argv: list[str]) -> int:
    """Run a command through the full ``davs`` CLI."""
    return main(argv)


def test_plot_davs_example_writes_png(tmp_path, capsys):
    out = tmp_path / "davs.png"
    assert run(["plot-davs", "--out", str(out), "--omega", "0.5"]) == 0
    data = out.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert "wrote" in capsys.readouterr().out


def test_plot_davs_from_npz(tmp_path):
    soi, cam, center, radius = example_ring(24, seed=3)
    npz = tmp_path / "ring.npz"
    np.savez(npz, soi_world=soi, camera_world=cam, center=center, radius=radius)
    out = tmp_path / "ring.png"
    assert run(["plot-davs", "--input", str(npz), "--out", str(out)]) == 0
    assert out.read_bytes().startswith(PNG_MAGIC)


def test_plot_davs_bad_input_is_an_error(tmp_path, capsys):
    npz = tmp_path / "bad.npz"
    np.savez(npz, soi_world=np.zeros((5, 3)))
    assert run(["plot-davs", "--input", str(npz), "--out", str(tmp_path / "x.png")]) == 2
    assert "missing arrays" in capsys.readouterr().err
    ring = tmp_path / "flat.npz"
    soi = np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [-0.1, 0.0, 0.0], [0.0, -0.1, 0.0]])
    np.savez(ring, soi_world=soi, camera_world=[0, -0.5, 0.3], center=np.zeros(3), radius=0.6)
    assert run(["plot-davs", "--input", str(ring), "--out", str(tmp_path / "y.png")]) == 2
    assert "V0" in capsys.readouterr().err
    assert not (tmp_path / "y.png").exists()


@pytest.mark.parametrize("content", [b"soi_world 0 0 0\n", b"", b"PK\x03\x04 torn"])
def test_plot_davs_input_that_is_not_an_npz_archive_is_one_line_naming_it(tmp_path, capsys,
                                                                           content):
    npz = tmp_path / "text.npz"
    npz.write_bytes(content)
    assert run(["plot-davs", "--input", str(npz), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"davs plot-davs: error: {npz} is not an .npz archive"], err
    one = tmp_path / "one.npz"  # a single .npy array under an .npz name
    with open(one, "wb") as fh:
        np.save(fh, np.zeros(3))
    assert run(["plot-davs", "--input", str(one), "--out", str(tmp_path / "x.png")]) == 2
    assert f"{one} is not an .npz archive" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_bench_davs_prints_medians(capsys):
    assert run(["bench", "davs", "--repeats", "3", "--pymanopt-repeats", "1"]) == 0
    out = capsys.readouterr().out
    for text in ("build_davs", " 16 points", " 36 points", " 64 points", "karcher_mean"):
        assert text in out
    if importlib.util.find_spec("pymanopt") is not None:
        assert "pymanopt" in out and "disagreement" in out


def test_plot_handles_edge_cases(tmp_path):
    from davs.viz import plot_davs, save_davs_png

    scene = example_ring()
    d0 = build_davs(*scene)
    at = build_davs(scene.soi_world, d0.centroid, scene.center, scene.radius)
    fig = plot_davs(at, scene.soi_world, omega=0.0)
    assert fig.axes
    path = save_davs_png(tmp_path / "at.png", at)  # no raw SOI: polygon only
    assert path.read_bytes().startswith(PNG_MAGIC)
    with pytest.raises(ValueError):
        plot_davs(d0, omega=1.5)


#: a bag's rim as CubeBagClean-v5 holds it (V0 under the bag, r = 3, the camera near its
#: fixed birth): the DAVS is small on its sphere, and its labels crowd together
CROWDED_SOI = np.array([
    [-0.31, 0.58, 1.47], [-0.28, 0.29, 1.47], [-0.28, 0.0, 1.47], [-0.28, -0.29, 1.47],
    [-0.31, -0.58, 1.48], [-0.21, -0.54, 1.47], [-0.1, -0.51, 1.47], [0.1, -0.3, 1.6],
    [0.1, 0.0, 1.6], [0.1, 0.3, 1.6], [-0.1, 0.51, 1.46], [-0.21, 0.54, 1.46]])
CROWDED_V0 = np.array([-0.66, 0.0, 0.13])
LABELS = {"P0", "O0", "P1", "P2", "V0", "v0", "v1", "v2"}


def _crowded():
    cam = np.array([1.04, -0.71, 2.5])
    cam = CROWDED_V0 + 3.0 * (cam - CROWDED_V0) / np.linalg.norm(cam - CROWDED_V0)
    return build_davs(CROWDED_SOI, cam, CROWDED_V0, 3.0), CROWDED_SOI


def _labels(fig) -> dict:
    """The point and direction labels' boxes in display pixels, and their points'."""
    from matplotlib.text import Annotation
    from mpl_toolkits.mplot3d import proj3d

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    out = {}
    for t in ax.texts:
        name = t.get_text().strip()
        if name not in LABELS:
            continue
        if isinstance(t, Annotation):
            out[name] = (t.get_window_extent(renderer), ax.transData.transform(t.xy))
        else:  # a 3-D text: its box where it is drawn, at its projected position
            x, y, _ = proj3d.proj_transform(t._x, t._y, t._z, ax.get_proj())
            pos = t.get_position()
            t.set_position((x, y))
            out[name] = (t.get_window_extent(renderer), ax.transData.transform((x, y)))
            t.set_position(pos)
    return out


@pytest.mark.parametrize("case", ["example", "example_omega0", "crowded", "crowded_omega05",
                                  "at_centroid"])
def test_davs_picture_labels_cover_neither_each_other_nor_the_points(case):
    from davs.viz import plot_davs

    scene = example_ring()
    if case.startswith("example"):
        d, soi = build_davs(*scene), scene.soi_world
    elif case.startswith("crowded"):
        d, soi = _crowded()
    else:
        d0 = build_davs(*scene)
        d, soi = build_davs(scene.soi_world, d0.centroid, scene.center, scene.radius), None
    omega = {"example_omega0": 0.0, "crowded_omega05": 0.5}.get(case, 1.0)
    labels = _labels(plot_davs(d, soi, omega=omega))
    assert {"P0", "O0", "P1", "P2", "V0", "v0"} <= set(labels), sorted(labels)
    names = sorted(labels)
    for i, a in enumerate(names):
        box = labels[a][0]
        for b in names[i + 1:]:
            assert not box.overlaps(labels[b][0]), (a, b)
        for b in names:
            x, y = labels[b][1]
            # another point's label may not sit on this point (a label on its own is fine)
            if b != a and not (case == "at_centroid" and {a, b} <= {"P0", "O0"}):
                assert not (box.x0 <= x <= box.x1 and box.y0 <= y <= box.y1), (a, b)


def test_davs_picture_legend_names_every_element():
    from davs.viz import plot_davs

    scene = example_ring()
    fig = plot_davs(build_davs(*scene), scene.soi_world, omega=0.5)
    legends = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend()]
    texts = [t.get_text() for lg in legends for t in lg.get_texts()]
    for needle in ("hemisphere", "V0", "SOI key-points", "SOI projected", "projection rays",
                   "polygon", "∂M'", "triangle P0–P1–P2", "geodesic P0 → O0", "camera P0",
                   "O0:", "P1, P2", "ω-sector", "ω = 0.5", "v0", "v1, v2"):
        assert any(needle in t for t in texts), (needle, texts)
    # without the raw SOI, none of its entries (it is not drawn)
    fig = plot_davs(build_davs(*scene))
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any("SOI key-points" in t or "rays" in t for t in texts)
    assert any("ω-sector" in t for t in texts)
