"""Tests of ``davs report``: tables from evaluation summaries, curves from monitor CSVs."""

from __future__ import annotations

import csv
import json

import pytest

from davs.cli import main
from davs.experiments.monitor import MONITOR_COLUMNS
from davs.experiments.report import build_report


def _eval(path, method, omega, seed, rate, length, reward, cam="fixed", ee="fixed",
          env="CubeBagClean-v1", dynamics="seen"):
    path.parent.mkdir(parents=True, exist_ok=True)
    d = {
        "meta": {"env_id": env, "camera_birth": cam, "ee_birth": ee, "dynamics": dynamics,
                 "shape": "train", "method": method, "omega": omega, "train_seed": seed},
        "summary": {"episodes": 10, "success_rate": rate, "mean_length": length,
                    "mean_reward": reward},
        "episodes": [],
    }
    path.write_text(json.dumps(d))


def _run(dirpath, method, omega, seed, n=60):
    dirpath.mkdir(parents=True, exist_ok=True)
    cfg = {"env_id": "CubeBagClean-v1", "method": method, "omega": omega, "seed": seed,
           "env": {"camera_birth": "fixed", "ee_birth": "fixed", "dynamics": "seen",
                   "shape": "train"}}
    (dirpath / "config.json").write_text(json.dumps(cfg))
    with open(dirpath / "monitor.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MONITOR_COLUMNS)
        for i in range(n):
            length = max(20, 200 - 3 * i) if method == "davs" else 200
            w.writerow([(i + 1) * 200, i, 0, 100.0 * (200 - length), 50.0 * (200 - length),
                        length, int(length < 200), "", 0, i])


def test_report_tables_and_curves(tmp_path, capsys):
    runs = tmp_path / "runs"
    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    _eval(runs / "davs_seed1" / "eval.json", "davs", 1.0, 1, 0.9, 50.0, 15000.0)
    _eval(runs / "ppo_seed0" / "eval.json", "ppo", None, 0, 0.0, 200.0, 0.5)
    _eval(runs / "t2" / "vs.json", "vs", None, 0, 0.5, 100.0, 9000.0, cam="random",
          ee="random")
    _eval(runs / "t2" / "vs_obst.json", "vs", None, 0, 0.3, 150.0, 5000.0, cam="random",
          ee="random", env="CubeBagObst-v1")
    _run(runs / "davs_seed0", "davs", 1.0, 0)
    _run(runs / "davs_seed1", "davs", 1.0, 1, n=50)
    _run(runs / "ppo_seed0", "ppo", None, 0)
    out = tmp_path / "report"
    assert main(["report", "--runs", str(runs), "--out", str(out), "--smooth", "5"]) == 0
    md = (out / "tables.md").read_text()
    # seed average of the two davs summaries, in the Fix Cam, Fix EE column
    assert "| Seen | DAVS (ω=1) | 45.0 / 15500.0 / 95.0 [2] |" in md
    assert "| Seen | w/o DAVS | 200.0 / 0.5 / 0.0 [1] |" in md
    assert "random camera and a random end-effector" in md
    assert "| VS | 100.0 / 9000.0 / 50.0 [1] | 150.0 / 5000.0 / 30.0 [1] | 40.0 |" in md
    assert "39 / 16107.1 / 100" in md  # the paper's cell for comparison
    pngs = list(out.glob("curves_*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary) == 4
    assert "wrote tables" in capsys.readouterr().out


def test_report_errors(tmp_path):
    with pytest.raises(ValueError, match="not a directory"):
        build_report(tmp_path / "missing", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no evaluation"):
        build_report(tmp_path / "empty", tmp_path / "out")
    assert main(["report", "--runs", str(tmp_path / "empty"), "--out", str(tmp_path)]) == 2


def test_report_runs_without_torch_or_sb3(tmp_path):
    """`davs report` reads monitors and evaluations only: it must not need the learning stack."""
    import subprocess
    import sys
    from pathlib import Path

    runs = Path(__file__).resolve().parents[1] / "results" / "v0"
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'stable_baselines3'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from davs.cli import main\n"
        f"sys.exit(main(['report', '--runs', {str(runs)!r}, '--out', {str(tmp_path)!r}]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "tables.md").exists() and list(tmp_path.glob("curves_*.png"))
