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
