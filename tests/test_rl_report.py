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


def test_variant_names_only_the_options_off_the_env_defaults():
    from davs.envs.config import CubeBagConfig
    from davs.experiments.report import variant

    env = CubeBagConfig.for_env("CubeBagClean-v1").to_dict()
    assert variant("CubeBagClean-v1", env) == ""
    # births, dynamics and shape have columns of their own
    assert variant("CubeBagClean-v1", {**env, "camera_birth": "random", "shape": "unseen"}) == ""
    assert (variant("CubeBagClean-v1", {**env, "camera_max_step_deg": 5.0, "fov_deg": 60.0})
            == "camera_max_step_deg=5, fov_deg=60")
    # v1's own defaults are not a variant of v1, but they are of v0
    assert variant("CubeBagClean-v0", env).startswith("camera_max_step_deg=2")
    # an option this davs does not know is a difference, never dropped
    assert variant("CubeBagClean-v1", {**env, "future_knob": 1}) == "future_knob=1"


def test_report_keeps_a_variant_apart_from_the_paper_cell(tmp_path):
    """A run at another camera tempo is its own group: never averaged into Table 1's cell."""
    from davs.envs.config import CubeBagConfig

    runs = tmp_path / "runs"
    env = CubeBagConfig.for_env("CubeBagClean-v1").to_dict()
    _eval(runs / "a" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    p = runs / "b" / "eval.json"
    _eval(p, "davs", 1.0, 0, 0.0, 200.0, 1.0)
    d = json.loads(p.read_text())
    d["meta"]["train_env"] = {**env, "camera_max_step_deg": 5.0}
    p.write_text(json.dumps(d))
    _run(runs / "a", "davs", 1.0, 0)
    _run(runs / "b", "davs", 1.0, 0)
    cfg = json.loads((runs / "b" / "config.json").read_text())
    cfg["env"] = {**env, "camera_max_step_deg": 5.0}
    (runs / "b" / "config.json").write_text(json.dumps(cfg))
    out = tmp_path / "report"
    build_report(runs, out, smooth=5)
    md = (out / "tables.md").read_text()
    assert "| Seen | DAVS (ω=1) | 40.0 / 16000.0 / 100.0 [1] |" in md
    assert "| default | DAVS (ω=1) | 0 | 10 | 40.0 | 16000.0 | 100.0 ± 0.0 |" in md
    assert "| camera_max_step_deg=5 | DAVS (ω=1) | 0 | 10 | 200.0 | 1.0 | 0.0 ± 0.0 |" in md
    names = sorted(p.name for p in out.glob("curves_*.png"))
    assert names == ["curves_CubeBagClean-v1_fixedcam_fixedee.png",
                     "curves_CubeBagClean-v1_fixedcam_fixedee_camera_max_step_deg-5.png"]


def test_curves_plot_success_length_and_return_in_that_order(tmp_path, monkeypatch):
    """The three panels read the monitor's success, length and discounted return columns."""
    from matplotlib.axes import Axes

    from davs.experiments import report

    runs = tmp_path / "runs"
    _run(runs / "davs_seed0", "davs", 1.0, 0, n=60)
    seen = []
    orig = Axes.plot

    def spy(self, x, y, *a, **k):
        seen.append((self.get_ylabel(), list(y)))
        return orig(self, x, y, *a, **k)

    monkeypatch.setattr(Axes, "plot", spy)
    report.learning_curves(report.find_runs(runs), tmp_path, smooth=1)
    assert len(seen) == 3
    success, length, ret = (y for _, y in seen)
    # the fixture's davs run: length 200 - 3 i (floored at 20), success once length < 200
    assert success[0] == 0.0 and success[-1] == 1.0
    assert length[0] == 200.0 and length[-1] == 23.0
    assert ret[0] == 0.0 and ret[-1] == pytest.approx(50.0 * 177)


def test_a_second_shorter_evaluation_of_a_seed_is_not_a_second_seed(tmp_path):
    runs = tmp_path / "runs"
    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    _eval(runs / "trace" / "davs_seed0_eval20.json", "davs", 1.0, 0, 0.0, 200.0, 1.0)
    d = json.loads((runs / "trace" / "davs_seed0_eval20.json").read_text())
    d["summary"]["episodes"] = 5  # fewer than the 10 of the first
    (runs / "trace" / "davs_seed0_eval20.json").write_text(json.dumps(d))
    _eval(runs / "davs_seed1" / "eval.json", "davs", 1.0, 1, 0.5, 100.0, 8000.0)
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "tables.md").read_text()
    assert "| Seen | DAVS (ω=1) | 70.0 / 12000.0 / 75.0 [2] |" in md
