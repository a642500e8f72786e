"""Tests of ``davs report``: tables from evaluation summaries, curves from monitor CSVs."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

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


def _table_rows(md, title):
    """The rows of the table under the paragraph starting ``**title``: each row's cells
    (stripped), the entries' first lines only (before ``<br>``)."""
    lines = md.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"**{title}"))
    rows, inside = [], False
    for ln in lines[start + 1:]:
        if ln.startswith("|"):
            inside = True
            if not ln.startswith("|---"):
                rows.append([c.strip().split("<br>")[0] for c in ln.strip("|").split("|")])
        elif inside:
            break
    return rows[1:]  # without the header


def _t1(md, env="CubeBagClean-v5"):
    """Table 1's rows of ``env`` as {(condition, method): [4 entries]} (paper rows apart:
    {(condition, method, "paper"): [...]})."""
    out, last = {}, None
    for cells in _table_rows(md, f"Table 1: {env}"):
        assert len(cells) == 6, cells  # the header's: condition, method, four cells
        if cells[0]:
            last = (cells[0], cells[1])
            out[last] = cells[2:]
        else:
            out[(*last, cells[1])] = cells[2:]
    return out


def _t2(md, envs="CubeBagClean-v5, CubeBagObst-v5"):
    """Table 2's rows as {method: [clean, obst, total, runs]}, and its paper rows as
    {(method, "paper"): [...]}; every row has the header's five cells."""
    out, last = {}, None
    for cells in _table_rows(md, f"Table 2: {envs}"):
        assert len(cells) == 5, cells
        if cells[0] == "paper":
            out[(last, "paper")] = cells[1:]
        else:
            last = cells[0]
            out[last] = cells[1:]
    return out


def _run_config(dirpath, method, omega, seed):
    """A run directory with a CubeBagClean-v1 fixed/fixed ``config.json``."""
    dirpath.mkdir(parents=True, exist_ok=True)
    cfg = {"env_id": "CubeBagClean-v1", "method": method, "omega": omega, "seed": seed,
           "env": {"camera_birth": "fixed", "ee_birth": "fixed", "dynamics": "seen",
                   "shape": "train"}}
    (dirpath / "config.json").write_text(json.dumps(cfg))


def _run(dirpath, method, omega, seed, n=60):
    _run_config(dirpath, method, omega, seed)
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
    t1 = _t1(md, "CubeBagClean-v1")
    assert t1["Seen", "w/ DAVS (ω=1)"][0] == "45.0 / 15500.0 / 95 [2]"
    assert t1["Seen", "w/o DAVS"][0] == "200.0 / 0.5 / 0 [1]"
    assert "**random camera, random EE**" in md
    t2 = _t2(md, "CubeBagClean-v1, CubeBagObst-v1")
    assert t2["VS"] == ["100.0 / 9000.0 / 50 [1]", "150.0 / 5000.0 / 30 [1]", "40", "1 / 1"]
    assert "39 / 16107.1 / 100" in md  # the paper's cell for comparison
    pngs = list(out.glob("curves_*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary) == 4
    assert "wrote tables" in capsys.readouterr().out


def test_report_errors(tmp_path, capsys):
    from davs.experiments.report import NoEvaluations

    with pytest.raises(ValueError, match="not a directory"):
        build_report(tmp_path / "missing", tmp_path / "out")
    assert main(["report", "--runs", str(tmp_path / "missing"), "--out",
                 str(tmp_path / "out")]) == 2
    (tmp_path / "empty").mkdir()
    with pytest.raises(NoEvaluations, match="no evaluation"):
        build_report(tmp_path / "empty", tmp_path / "out")
    capsys.readouterr()
    assert main(["report", "--runs", str(tmp_path / "empty"), "--out",
                 str(tmp_path / "out")]) == 1
    assert capsys.readouterr().err == (
        f"davs report: error: no evaluation under {tmp_path / 'empty'} (searched 0 *.json "
        f"file(s), found 0 run folder(s)): write one with `davs evaluate --checkpoint RUN "
        f"--out RUN/eval.json`\n")
    assert not (tmp_path / "out").exists()


def test_run_folders_without_any_evaluation_exit_1_and_write_nothing(tmp_path, capsys):
    """docs/learning.md's chain wrote its evaluation into the current folder: the report
    over the runs found none, said "Built from 0 evaluation file(s)", wrote an empty table
    and exited 0."""
    runs = tmp_path / "runs"
    _run(runs / "davs_seed0", "davs", 1.0, 0)
    _run(runs / "ppo_seed0", "ppo", None, 0)
    (runs / "notes.json").write_text("{}")  # a JSON that is not an evaluation
    out = tmp_path / "report"
    assert main(["report", "--runs", str(runs), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert err == [f"davs report: error: no evaluation under {runs} (searched 3 *.json "
                   f"file(s), found 2 run folder(s)): write one with `davs evaluate "
                   f"--checkpoint RUN --out RUN/eval.json`"]
    assert captured.out == "" and not out.exists()
    # a partial grid: one evaluation beside the runs still training reports, exit 0
    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    assert main(["report", "--runs", str(runs), "--out", str(out)]) == 0
    assert "Built from 1 evaluation file(s) and 2 run(s)" in (out / "tables.md").read_text()


def test_report_runs_without_torch_or_sb3(tmp_path):
    """`davs report` reads monitors and evaluations only: it must not need the learning stack."""
    import subprocess
    import sys
    from pathlib import Path

    # one committed cell (4 runs, one curve figure): the same modules as the whole results/v0
    runs = Path(__file__).resolve().parents[1] / "results" / "v0" / "clean_fixcam_fixee"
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
    assert _t1(md, "CubeBagClean-v1")["Seen", "w/ DAVS (ω=1)"][0] == "40.0 / 16000.0 / 100 [1]"
    assert "| default | DAVS (ω=1) | 0 | 10 | 40.0 | 16000.0 | 100.0 |" in md
    assert "| camera_max_step_deg=5 | DAVS (ω=1) | 0 | 10 | 200.0 | 1.0 | 0.0 |" in md
    names = sorted(p.name for p in out.glob("curves_*.png"))
    assert names == ["curves_CubeBagClean-v1_fixedcam_fixedee.png",
                     "curves_CubeBagClean-v1_fixedcam_fixedee_camera_max_step_deg-5.png"]


def test_curves_plot_success_length_and_return_in_that_order(tmp_path, monkeypatch):
    """The three panels read the monitor's success, length and undiscounted return columns:
    the reward the tables print (the curves plotted the discounted return, about 15 k,
    beside tables of about 18 k)."""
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
    # the fixture's return is 100 (200 - length), its discounted return half that
    assert ret[0] == 0.0 and ret[-1] == pytest.approx(100.0 * 177)
    monkeypatch.undo()
    (_, fig), = report.curve_figures(report.find_runs(runs), smooth=1)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "success rate ↑", "episode length ↓", "episode reward ↑ (undiscounted)"]


def test_the_curves_are_trailing_moving_averages_over_fewer_episodes_at_the_start(
        tmp_path, monkeypatch):
    """Each point averages the ``smooth`` episodes up to it, or all of them before the
    ``smooth``-th: the first point is the first episode's value, not a third of it."""
    from matplotlib.axes import Axes

    from davs.experiments import report

    d = tmp_path / "runs" / "ppo_seed0"
    _run_config(d, "ppo", None, 0)
    with open(d / "monitor.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MONITOR_COLUMNS)
        for i, (ok, n) in enumerate([(1, 10), (0, 20), (0, 30), (0, 40), (1, 50), (1, 60)]):
            w.writerow([(i + 1) * 100, i, 0, 7.0 * n, 1.0, n, ok, "", 0, i])
    seen = []
    orig = Axes.plot

    def spy(self, x, y, *a, **k):
        seen.append((list(x), list(y)))
        return orig(self, x, y, *a, **k)

    monkeypatch.setattr(Axes, "plot", spy)
    report.curve_figures(report.find_runs(tmp_path / "runs"), smooth=3)
    (x, success), (_, length), (_, ret) = seen
    assert (x[0], x[-1]) == (100.0, 600.0)
    assert (success[0], success[-1]) == (pytest.approx(1.0), pytest.approx(2 / 3))
    assert (length[0], length[-1]) == (pytest.approx(10.0), pytest.approx(50.0))
    assert (ret[0], ret[-1]) == (pytest.approx(70.0), pytest.approx(350.0))


def _checkpoint(path, checkpoint):
    """Name the checkpoint an evaluation JSON evaluated (``meta.checkpoint``)."""
    d = json.loads(path.read_text())
    d["meta"]["checkpoint"] = str(checkpoint)
    path.write_text(json.dumps(d))


def test_a_second_shorter_evaluation_of_a_run_is_not_a_second_run(tmp_path):
    runs = tmp_path / "runs"
    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    _eval(runs / "trace" / "davs_seed0_eval20.json", "davs", 1.0, 0, 0.0, 200.0, 1.0)
    d = json.loads((runs / "trace" / "davs_seed0_eval20.json").read_text())
    d["summary"]["episodes"] = 5  # fewer than the 10 of the first
    (runs / "trace" / "davs_seed0_eval20.json").write_text(json.dumps(d))
    _eval(runs / "davs_seed1" / "eval.json", "davs", 1.0, 1, 0.5, 100.0, 8000.0)
    # the trace evaluated the same checkpoint as davs_seed0/eval.json, named from elsewhere
    _checkpoint(runs / "davs_seed0" / "eval.json", "/elsewhere/runs/davs_seed0/final")
    _checkpoint(runs / "trace" / "davs_seed0_eval20.json", "/elsewhere/runs/davs_seed0/final")
    _checkpoint(runs / "davs_seed1" / "eval.json", "/elsewhere/runs/davs_seed1/final")
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "tables.md").read_text()
    assert _t1(md, "CubeBagClean-v1")["Seen", "w/ DAVS (ω=1)"][0] == "70.0 / 12000.0 / 75 [2]"


# ---------------------------------------------------------------------------- runs.md, learning
Z95 = 1.959963984540054  # the normal 97.5 % quantile


def _monitor(dirpath, rows, method="ppo", omega=None, seed=0):
    """A run directory whose monitor has ``rows`` of ``(timesteps, success, return)`` (an
    optional 4th item is the sim failure)."""
    _run_config(dirpath, method, omega, seed)
    with open(dirpath / "monitor.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MONITOR_COLUMNS)
        for i, (t, ok, ret, *fail) in enumerate(rows):
            w.writerow([t, i, 0, ret, ret, 50 if ok else 200, int(ok),
                        fail[0] if fail else "", 0, i])
    return dirpath


def _stats(dirpath):
    from davs.experiments.monitor_csv import read_monitor
    from davs.experiments.report import learning_stats

    return learning_stats(read_monitor(dirpath / "monitor.csv"))


def _wilson(k, n, z=Z95):
    """The Wilson score interval, written out here from its formula."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def _t_ci(x):
    """Student t 95 % interval of the mean of ``x``, from its formula."""
    from scipy import stats

    n = len(x)
    m = sum(x) / n
    s = math.sqrt(sum((v - m) ** 2 for v in x) / (n - 1))
    h = stats.t.ppf(0.975, n - 1) * s / math.sqrt(n)
    return m, m - h, m + h


def test_first_success_is_the_first_successful_episode(tmp_path):
    rows = [((i + 1) * 100, i in (7, 9), 1.0) for i in range(20)]
    st = _stats(_monitor(tmp_path / "a", rows))
    assert (st.first_success_step, st.first_success_episode) == (800, 7)
    assert (st.last_episode_step, st.episodes, st.sim_failures) == (2000, 20, 0)
    assert st.final_steps is None  # no final checkpoint given
    none = _stats(_monitor(tmp_path / "b", [((i + 1) * 100, False, 0.0, "nan") for i in
                                            range(5)]))
    assert (none.first_success_step, none.first_success_episode) == (None, None)
    assert none.sim_failures == 5


def test_steps_to_50_and_90_use_full_50_episode_windows(tmp_path):
    # Successes from episode 35 on: the window ending at episode i (i >= 49) holds i - 34 of
    # them, 25 (50 %) first at i = 59, 45 (90 %) first at i = 79; episode i ends at
    # (i + 1) * 100 steps.
    rows = [((i + 1) * 100, i >= 35, 0.0) for i in range(100)]
    st = _stats(_monitor(tmp_path / "a", rows))
    assert (st.steps_to_50, st.steps_to_90) == (6000, 8000)
    # A lucky first episode is 100 % over a window of one: it must not count.
    lucky = _stats(_monitor(tmp_path / "b", [((i + 1) * 100, i == 0, 0.0) for i in range(60)]))
    assert (lucky.steps_to_50, lucky.steps_to_90) == (None, None)
    assert lucky.first_success_step == 100
    # 25 successes, then failures: the first full window (episode 49) is exactly 50 %.
    front = _stats(_monitor(tmp_path / "c", [((i + 1) * 100, i < 25, 0.0) for i in range(60)]))
    assert (front.steps_to_50, front.steps_to_90) == (5000, None)


def _two_windows(success_prev, success_last, ret_prev, ret_last):
    """40 episodes ending every 500 steps up to 20 000: 20 in (0, 10 000], 20 in
    (10 000, 20 000]; the step-10 000 episode belongs to the previous window."""
    rows = []
    for i in range(40):
        last = i >= 20
        ok = (success_last if last else success_prev)(i)
        ret = (ret_last if last else ret_prev)(i)
        rows.append(((i + 1) * 500, ok, ret))
    return rows


def test_still_improving_yes_with_newcombe_and_welch_intervals(tmp_path):
    from scipy import stats

    rows = _two_windows(lambda i: False, lambda i: True,
                        lambda i: 2.0 * (i % 2), lambda i: 10.0 + 6.0 * (i % 2))
    im = _stats(_monitor(tmp_path / "a", rows)).improvement
    assert im.verdict is True and im.reason is None
    assert (im.last_episodes, im.previous_episodes) == (20, 20)
    assert (im.success_last, im.success_previous, im.success_diff) == (1.0, 0.0, 1.0)
    # Newcombe (method 10): (d - sqrt((p1 - l1)^2 + (u2 - p2)^2), d + sqrt((u1 - p1)^2 +
    # (p2 - l2)^2)); for 20/20 and 0/20 the Wilson bounds are l1 = n / (n + z^2) = 1 - gap,
    # u2 = z^2 / (n + z^2) = gap, u1 = 1, l2 = 0.
    gap = Z95 ** 2 / (20 + Z95 ** 2)
    assert gap == pytest.approx(_wilson(0, 20)[1])
    assert im.success_diff_ci95 == pytest.approx((1 - math.sqrt(2) * gap, 1.0))
    # Welch: the previous window alternates 0, 2 (mean 1, variance 20/19), the last 10, 16
    # (mean 13, variance 9 * 20/19): s^2/n = 1/19 and 9/19, se = sqrt(10/19), and the
    # Welch-Satterthwaite df = (10/19)^2 / ((1/19)^2/19 + (9/19)^2/19) = 1900/82 (not the
    # pooled test's 38).
    se = math.sqrt(10 / 19)
    h = stats.t.ppf(0.975, 1900 / 82) * se
    assert im.return_diff == pytest.approx(12.0)
    assert im.return_diff_ci95 == pytest.approx((12.0 - h, 12.0 + h), rel=1e-9)
    assert (im.return_last, im.return_previous) == (pytest.approx(13.0), pytest.approx(1.0))


def test_still_improving_compares_the_undiscounted_returns():
    """The return windows read ``return``, not ``discounted_return``: here the return rose
    by 12 while the discounted one fell."""
    from davs.experiments.report import still_improving

    rows = [{"timesteps": (i + 1) * 500, "success": False, "sim_failure": None,
             "return": (13.0 if i >= 20 else 1.0) + (i % 2) - 0.5,
             "discounted_return": (1.0 if i >= 20 else 13.0) + (i % 2) - 0.5}
            for i in range(40)]
    im = still_improving(rows, window_steps=10_000)
    assert (im.return_last, im.return_previous) == (pytest.approx(13.0), pytest.approx(1.0))
    assert im.return_diff == pytest.approx(12.0) and im.return_diff_ci95[0] > 0
    assert im.verdict is True


@pytest.mark.parametrize("which", ["success", "return"])
def test_either_interval_above_zero_is_still_improving(tmp_path, which):
    # success 0 % -> 100 % while the return falls; or the same success rate and a return up
    # by 10 (+-1)
    if which == "success":
        rows = _two_windows(lambda i: False, lambda i: True,
                            lambda i: 10.0 + 2.0 * (i % 2), lambda i: 2.0 * (i % 2))
    else:
        rows = _two_windows(lambda i: i % 2 == 0, lambda i: i % 2 == 0,
                            lambda i: 2.0 * (i % 2), lambda i: 10.0 + 2.0 * (i % 2))
    im = _stats(_monitor(tmp_path / "a", rows)).improvement
    assert im.verdict is True
    assert (im.success_diff_ci95[0] > 0) == (which == "success")
    assert (im.return_diff_ci95[0] > 0) == (which == "return")


def test_a_flat_run_is_not_still_improving(tmp_path):
    rows = _two_windows(lambda i: i % 2 == 0, lambda i: i % 2 == 0,
                        lambda i: 3.0 * (i % 2), lambda i: 3.0 * (i % 2))
    im = _stats(_monitor(tmp_path / "a", rows)).improvement
    assert im.verdict is False and im.reason is None
    assert im.success_diff == 0.0 and im.return_diff == 0.0
    assert im.success_diff_ci95[0] < 0 < im.success_diff_ci95[1]
    assert im.return_diff_ci95[0] < 0 < im.return_diff_ci95[1]


def test_a_window_with_fewer_than_two_episodes_has_no_verdict(tmp_path):
    # 10 episodes up to step 10 000, then one at 25 000: the last window (15 000, 25 000]
    # holds one episode.
    rows = [((i + 1) * 1000, False, 0.0) for i in range(10)] + [(25_000, True, 5.0)]
    im = _stats(_monitor(tmp_path / "a", rows)).improvement
    assert im.verdict is None and "1 episode" in im.reason
    assert (im.last_episodes, im.previous_episodes) == (1, 5)
    assert im.success_diff is None and im.return_diff_ci95 is None


def test_learning_md_and_json(tmp_path, capsys):
    runs = tmp_path / "runs"
    _monitor(runs / "up", _two_windows(lambda i: False, lambda i: True,
                                       lambda i: 2.0 * (i % 2), lambda i: 10.0 + 2.0 * (i % 2)),
             method="davs", omega=1.0, seed=3)
    _monitor(runs / "flat", _two_windows(lambda i: i % 2 == 0, lambda i: i % 2 == 0,
                                         lambda i: 3.0 * (i % 2), lambda i: 3.0 * (i % 2)),
             seed=1)
    _monitor(runs / "short", [((i + 1) * 1000, False, 0.0) for i in range(10)]
             + [(25_000, True, 5.0)], seed=2)
    _eval(runs / "up" / "eval.json", "davs", 1.0, 3, 1.0, 40.0, 16000.0)  # one, to report
    out = tmp_path / "report"
    assert main(["report", "--runs", str(runs), "--out", str(out), "--smooth", "5"]) == 0
    printed = capsys.readouterr().out
    for kind, name in (("runs", "runs.md"), ("learning", "learning.md"),
                       ("learning_json", "learning.json")):
        assert f"wrote {kind}: {out / name}" in printed
    md = (out / "learning.md").read_text()
    # ppo before davs; 50 % of the last 20 successes; --smooth 5 does not move the 50-episode
    # window (40 episodes: never full, so no "steps to 50 %")
    # no final/: final steps "–", the last episode's step beside it
    assert ("| ppo (w/o DAVS) | 1 | – | 20000 | 40 | 0 | 500, 0 | – | – | 50.0 % vs 50.0 % "
            "(+0.0 " in md)
    assert "| ppo (w/o DAVS) | 2 | – | 25000 | 11 | 0 | 25000, 10 | – | – | – | – | – |" in md
    assert ("| davs (ω=1) | 3 | – | 20000 | 40 | 0 | 10500, 20 | – | – | 100.0 % vs 0.0 % "
            "(+100.0 [" in md)
    assert md.index("| ppo (w/o DAVS) | 1 |") < md.index("| davs (ω=1) | 3 |")
    lines = {ln.split(" | ")[1]: ln for ln in md.splitlines()
             if ln.startswith(("| ppo", "| davs"))}
    assert lines["1"].endswith("| no |") and lines["3"].endswith("| yes |")
    assert lines["2"].endswith("| – |")
    j = json.loads((out / "learning.json").read_text())
    assert (j["improvement_window_steps"], j["success_window_episodes"]) == (10_000, 50)
    by_seed = {r["seed"]: r for r in j["runs"]}
    assert by_seed[3]["improvement"]["verdict"] is True
    assert by_seed[1]["improvement"]["verdict"] is False
    assert by_seed[2]["improvement"]["verdict"] is None
    assert by_seed[2]["first_success_step"] == 25_000
    assert isinstance(json.loads((out / "summary.json").read_text()), list)


def _eval_eps(path, seed, episodes, method="davs", omega=1.0, checkpoint=None):
    """An evaluation JSON of ``episodes``: ``(success, length, reward, sim_failure)``, of
    ``checkpoint`` (default: none named)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    eps = [{"seed": i, "success": ok, "length": n, "reward": r, "discounted_return": r,
            "sim_failure": f, "davs_fallback": 0} for i, (ok, n, r, f) in enumerate(episodes)]
    k = sum(e["success"] for e in eps)
    d = {"meta": {"env_id": "CubeBagClean-v1", "camera_birth": "fixed", "ee_birth": "fixed",
                  "dynamics": "seen", "shape": "train", "method": method, "omega": omega,
                  "train_seed": seed, "checkpoint": checkpoint},
         "summary": {"episodes": len(eps), "success_rate": k / len(eps),
                     "mean_length": 0.0, "mean_reward": 0.0},
         "episodes": eps}
    path.write_text(json.dumps(d))


def test_runs_md_rows_per_seed_and_pooled(tmp_path):
    # seed 0: 3/10 successes, seed 1: 7/10 (one failure a sim failure). A success takes 50
    # steps for 100.0 reward, a failure 200 steps for 1.0: length and reward differ in every
    # row, and so do the two seeds.
    s0 = [(True, 50, 100.0, None)] * 3 + [(False, 200, 1.0, None)] * 7
    s1 = ([(True, 50, 100.0, None)] * 7 + [(False, 200, 1.0, None)] * 2
          + [(False, 200, 1.0, "nan_state")])
    runs = tmp_path / "runs"
    # seed 1 first in path order; and a shorter second evaluation of seed 0's checkpoint,
    # never counted
    _eval_eps(runs / "a" / "eval.json", 1, s1, checkpoint="/x/davs_seed1/final")
    _eval_eps(runs / "b" / "eval.json", 0, s0, checkpoint="/x/davs_seed0/final")
    _eval_eps(runs / "c" / "short.json", 0, [(True, 10, 500.0, None)] * 5,
              checkpoint="/x/davs_seed0/final")
    _eval_eps(runs / "d" / "ppo.json", 0, [(False, 200, 0.5, None), (False, 200, 0.25, None)],
              method="ppo", omega=None, checkpoint="/x/ppo_seed0/final")
    res = build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "runs.md").read_text()
    assert res["runs"] == str(tmp_path / "out" / "runs.md")

    def row(name, seed, run, eps, fails):
        lengths = [float(n) for _, n, _, _ in eps]
        rewards = [r for _, _, r, _ in eps]
        k = sum(ok for ok, *_ in eps)
        lo, hi = _wilson(k, len(eps))
        ml, ml_lo, ml_hi = _t_ci(lengths)
        mr, mr_lo, mr_hi = _t_ci(rewards)
        pct = f"{100 * k / len(eps):.1f}".removesuffix(".0")
        return (f"| {name} | {seed} | {run} | – | {len(eps)} | {ml:.1f} [{ml_lo:.1f}, "
                f"{ml_hi:.1f}] | "
                f"{mr:.3f} [{mr_lo:.3f}, {mr_hi:.3f}] | {pct} % [{100 * lo:.1f}, "
                f"{100 * hi:.1f}] | {fails} |")

    r0, r1 = row("davs (ω=1)", 0, "/x/davs_seed0", s0, 0), \
        row("davs (ω=1)", 1, "/x/davs_seed1", s1, 1)
    pooled = row("davs (ω=1)", "pooled", "2 run(s)", s0 + s1, 1)
    assert r0.startswith("| davs (ω=1) | 0 | /x/davs_seed0 | – | 10 | 155.0 [")
    assert "| 30 % [" in r0
    assert "| 70.300 [" in r1 and "| 70 % [" in r1
    # pooled: 10/20, Wilson of 10/20 = 0.5 -+ z sqrt(1/80 + z^2/1600) / (1 + z^2/20)
    half = Z95 * math.sqrt(0.25 / 20 + Z95 ** 2 / 1600) / (1 + Z95 ** 2 / 20)
    assert f"| 50 % [{100 * (0.5 - half):.1f}, {100 * (0.5 + half):.1f}] |" in pooled
    assert "| 50 % [29.9, 70.1] |" in pooled
    assert "| 20 | 125.0 [" in pooled and "| 50.500 [" in pooled
    assert r0 in md and r1 in md and pooled in md
    assert md.index(r0) < md.index(r1) < md.index(pooled)
    # two constant-length ppo episodes: the length's interval has no width, the mean alone
    assert "| ppo (w/o DAVS) | 0 | /x/ppo_seed0 | – | 2 | 200.0 | 0.375 [" in md
    assert md.index("| ppo (w/o DAVS) | pooled |") < md.index(r0)


def test_runs_md_without_episodes_shows_the_summary_and_no_pooled_row(tmp_path):
    runs = tmp_path / "runs"
    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0)
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "runs.md").read_text()
    # no run folder and no checkpoint named: the file is its own run
    assert "| davs (ω=1) | 0 | davs_seed0/eval.json | – | 10 | 40.0 | 16000.000 | 100 % | – |" \
        in md
    assert "| davs (ω=1) | pooled | 1 run(s) | – | – | – | – | – | – |" in md


def _traced_eval(path, method, omega, seed, successes, behaviour, **meta):
    path.parent.mkdir(parents=True, exist_ok=True)
    d = {"meta": {"env_id": "CubeBagClean-v3", "camera_birth": "fixed", "ee_birth": "fixed",
                  "dynamics": "seen", "shape": "train", "method": method, "omega": omega,
                  "train_seed": seed, **meta},
         "summary": {"episodes": 20, "successes": successes, "success_rate": successes / 20,
                     "mean_length": 30.0, "mean_reward": 1.0},
         "episodes": [],
         "behaviour": {k: {"mean": v, "std": 0.0, "min": v, "max": v}
                       for k, v in behaviour.items()}}
    path.write_text(json.dumps(d))


def test_behaviour_md_puts_each_figure_in_its_column(tmp_path):
    from davs.experiments.report import BEHAVIOUR_COLUMNS

    keys = [k for _, ks, _ in BEHAVIOUR_COLUMNS for k in ks]
    # every figure a distinct value, so that a swapped column shows
    full = {k: 1.0 + i for i, k in enumerate(keys)}
    _traced_eval(tmp_path / "runs" / "davs_seed1" / "trace.json", "davs", 1.0, 1, 19, full)
    old = {k: v for k, v in full.items() if not k.startswith(("potential", "mouth"))}
    _traced_eval(tmp_path / "runs" / "oracle.json", "oracle", None, None, 20, old)
    # a trace of a checkpoint that is not its run's final (e.g. the 50 k final of a run
    # extended since): its step is marked
    _traced_eval(tmp_path / "runs" / "davs_seed2_320.json", "davs", 1.0, 2, 3, full,
                 num_timesteps=320, checkpoint="x/davs_seed2/checkpoints/step_000000320")
    _eval(tmp_path / "runs" / "untraced.json", "ppo", None, 0, 0.5, 100.0, 2.0,
          env="CubeBagClean-v3")
    md = (tmp_path / "out" / "behaviour.md")
    build_report(tmp_path / "runs", tmp_path / "out")
    rows = [r for r in md.read_text().splitlines() if r.startswith("| ")]
    head = [c.strip() for c in rows[0].strip("|").split("|")]
    assert head[:4] == ["policy", "seed", "step", "success"]
    cells = {tuple(c.strip() for c in r.strip("|").split("|")[:2]):
             [c.strip() for c in r.strip("|").split("|")] for r in rows[2:]}
    # the untraced evaluation has no row
    assert set(cells) == {("davs (ω=1)", "1"), ("davs (ω=1)", "2"), ("oracle", "–")}
    davs, oracle = cells[("davs (ω=1)", "1")], cells[("oracle", "–")]
    assert davs[2:4] == ["–", "19/20"] and oracle[2:4] == ["–", "20/20"]
    assert cells[("davs (ω=1)", "2")][2:4] == ["320 (not final)", "3/20"]
    for (h, ks, nd), cell in zip(BEHAVIOUR_COLUMNS, davs[4:], strict=True):
        assert head[4 + BEHAVIOUR_COLUMNS.index((h, ks, nd))] == h
        sep = " → " if "→" in h else ", "
        assert cell == sep.join(f"{full[k]:.{nd}f}" for k in ks), h
    # an old trace without potential and mouth area: those cells are dashes
    col = {h: c for (h, _, _), c in zip(BEHAVIOUR_COLUMNS, oracle[4:], strict=True)}
    assert col["Φ drawdown"] == "–" and col["opening: mouth area at birth → most (units²)"] \
        == "– → –"
    assert col["camera path (°)"] == f"{full['camera_path_deg']:.1f}"


def test_finished_only_leaves_out_runs_still_training_and_torn_finals(tmp_path, capsys):
    import shutil
    from pathlib import Path

    v1 = Path(__file__).resolve().parents[1] / "results" / "v1" / "clean_fixcam_fixee"
    runs = tmp_path / "runs"
    for name, final in (("davs_seed0", "whole"), ("ppo_seed0", "none"),
                        ("ppo_seed1", "torn")):
        d = runs / name
        d.mkdir(parents=True)
        for f in ("config.json", "monitor.csv"):
            shutil.copy(v1 / name / f, d / f)
        if final != "none":
            shutil.copytree(v1 / name / "final", d / "final")
        if final == "torn":
            model = d / "final" / "model.zip"
            model.write_bytes(model.read_bytes()[:1000])

    _eval(runs / "davs_seed0" / "eval.json", "davs", 1.0, 0, 1.0, 40.0, 16000.0,
          env="CubeBagClean-v1")

    def learning_runs(out, *flag):
        assert main(["report", "--runs", str(runs), "--out", str(out), *flag]) == 0
        data = json.loads((out / "learning.json").read_text())
        return sorted((r["method"], r["seed"]) for r in data["runs"])

    assert learning_runs(tmp_path / "all") == [("davs", 0), ("ppo", 0), ("ppo", 1)]
    assert learning_runs(tmp_path / "fin", "--finished-only") == [("davs", 0)]


# ---------------------------------------------------------------------------- runs and tasks
RESULTS = Path(__file__).resolve().parents[1] / "results"


def _copy_run(src, dst, eval_edit=None):
    """A run folder's config.json, eval.json and final/meta.json (what the tables read)."""
    (dst / "final").mkdir(parents=True)
    shutil.copy(src / "config.json", dst / "config.json")
    shutil.copy(src / "final" / "meta.json", dst / "final" / "meta.json")
    d = json.loads((src / "eval.json").read_text())
    if eval_edit is not None:
        eval_edit(d)
    (dst / "eval.json").write_text(json.dumps(d))


def _summary_row(out, **where):
    rows = [a for a in json.loads((out / "summary.json").read_text())
            if all(a[k] == v for k, v in where.items())]
    assert len(rows) == 1, rows
    return rows[0]


def test_a_policy_trained_on_another_task_is_never_pooled_into_a_cell(tmp_path):
    """Beside results/v3's davs seed 0, results/v1's davs seed 1, evaluated with --env
    CubeBagClean-v3: the v3 cell read "110.5 / 8948.2 / 50.0 [2]", the v1-trained policy
    counted as its seed 1."""
    from davs.envs.config import CubeBagConfig

    runs = tmp_path / "runs"
    _copy_run(RESULTS / "v3" / "clean_fixcam_fixee" / "davs_seed0", runs / "v3" / "davs_seed0")

    def on_v3(d):  # what `davs evaluate --env CubeBagClean-v3` of the v1 checkpoint writes
        d["meta"]["env_id"] = "CubeBagClean-v3"
        d["meta"]["env"] = CubeBagConfig.for_env("CubeBagClean-v3").to_dict()

    _copy_run(RESULTS / "v1" / "clean_fixcam_fixee" / "davs_seed1", runs / "v1" / "davs_seed1",
              on_v3)
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "tables.md").read_text()
    assert _t1(md)["Seen", "w/ DAVS (ω=1)"][0] == "21.1 / 17895.9 / 100 [1]"
    assert "110.5 / 8948.2" not in md
    # the v1 policy is a group of its own: trained on v1, evaluated on v3's task
    assert ("| CubeBagClean-v1 → CubeBagClean-v5 | fixed | fixed | seen | train | default | "
            "DAVS (ω=1) | 1 | 100 | 200.0 | 0.1 | 0.0 |") in md
    v3 = _summary_row(out, env_id="CubeBagClean-v5", method="davs")
    assert (v3["evaluated_on"], v3["runs"], v3["train_env_ids"], v3["train_seeds"]) == (
        "CubeBagClean-v5", ["v3/davs_seed0"], ["CubeBagClean-v3"], [0])
    v1 = _summary_row(out, env_id="CubeBagClean-v1")
    assert (v1["evaluated_on"], v1["runs"], v1["train_seeds"]) == (
        "CubeBagClean-v5", ["v1/davs_seed1"], [1])
    # runs.md and the layouts keep them apart too; no layout for a task nothing was
    # evaluated on
    assert "**CubeBagClean-v1, evaluated on CubeBagClean-v5: fixed camera" in \
        (out / "runs.md").read_text()
    assert "Table 1: CubeBagClean-v1" not in md


def test_runs_of_one_task_pool_under_its_newest_id_and_two_folders_are_two_runs(tmp_path):
    """CubeBagClean-v3 and -v4 are one task: their runs pool, labelled CubeBagClean-v5 so
    that the v5 layouts find them; two run folders of seed 0 are two runs."""
    from davs.envs.config import CubeBagConfig

    runs = tmp_path / "runs"
    for env, rate, length in (("CubeBagClean-v3", 1.0, 20.0), ("CubeBagClean-v4", 0.5, 60.0)):
        d = runs / env / "clean_fixcam_fixee" / "davs_seed0"
        _eval(d / "eval.json", "davs", 1.0, 0, rate, length, 100.0 * rate, env=env)
        cfg = {"env_id": env, "method": "davs", "omega": 1.0, "seed": 0,
               "env": CubeBagConfig.for_env(env).to_dict()}
        (d / "config.json").write_text(json.dumps(cfg))
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "tables.md").read_text()
    assert "**Table 1: CubeBagClean-v5**" in md
    assert "Table 1: CubeBagClean-v3" not in md  # drawn once, under the newest id
    assert _t1(md)["Seen", "w/ DAVS (ω=1)"][0] == "40.0 / 75.0 / 75 [2]"
    assert ("CubeBagClean-v5 stands for CubeBagClean-v3, CubeBagClean-v4, CubeBagClean-v5, "
            "one task (`davs.env_specs.SAME_TASK`): its cells pool the runs trained on any of them "
            "(here: CubeBagClean-v3, CubeBagClean-v4).") in md
    row = _summary_row(out, env_id="CubeBagClean-v5")
    assert row["train_seeds"] == [0, 0] and row["n_seeds"] == 2
    assert row["runs"] == ["CubeBagClean-v3/clean_fixcam_fixee/davs_seed0",
                           "CubeBagClean-v4/clean_fixcam_fixee/davs_seed0"]
    assert row["train_env_ids"] == ["CubeBagClean-v3", "CubeBagClean-v4"]
    runs_md = (out / "runs.md").read_text()
    assert runs_md.count("| davs (ω=1) | 0 |") == 2


def test_the_v3_results_keep_their_cells_traces_of_a_run_are_not_more_runs(tmp_path):
    """results/v3 as committed: each run's 20-episode trace (in trace/, naming the run's
    final checkpoint by another clone's path) is not a second run; the cells are the
    committed report's, now labelled CubeBagClean-v5."""
    out = tmp_path / "out"
    build_report(RESULTS / "v3", out, finished_only=True)
    md = (out / "tables.md").read_text()
    assert "**Table 1: CubeBagClean-v5**" in md
    # the pooled rows of results/v3/README.md, intervals included
    for row in ("| Seen | w/o DAVS | 19.8 / 18029.6 / 100 [2]<br>[19.6, 19.9] / [18016.7, "
                "18042.6] / [98.1, 100] | – | 200.0 / 3.6 / 0 [1]<br>[200.0, 200.0] / [3.5, 3.6] "
                "/ [0, 3.7] | – |",
                "| Seen | w/ DAVS (ω=1) | 20.0 / 18006.3 / 100 [2]<br>[19.8, 20.2] / [17989.4, "
                "18023.2] / [98.1, 100] | – | 19.7 / 18038.9 / 100 [1]<br>[19.3, 20.0] / "
                "[18004.4, 18073.5] / [96.3, 100] | – |",
                "| | paper | 200 / 0.3 / 0 | 104.4 / 9561.8 / 66 | 164.7 / 3537 / 23 | 110.5 / "
                "8958.9 / 49 |"):
        assert row in md, row
    # the seed-0 and seed-1 runs apart, below
    per_seed = _table_rows(md, "Table 1 per seed: CubeBagClean-v5")
    assert per_seed[:4] == [
        ["Seen", "w/o DAVS", "0", "19.7 / 18037.6 / 100", "–", "200.0 / 3.6 / 0", "–"],
        ["Seen", "w/o DAVS", "1", "19.8 / 18021.7 / 100", "–", "–", "–"],
        ["Seen", "w/ DAVS (ω=1)", "0", "21.1 / 17895.9 / 100", "–", "19.7 / 18038.9 / 100",
         "–"],
        ["Seen", "w/ DAVS (ω=1)", "1", "18.9 / 18116.8 / 100", "–", "–", "–"]]
    # VS is not a Table 1 row: it is in the list of every group
    assert ("| CubeBagClean-v5 | fixed | fixed | seen | train | default | VS | 0 | 100 | "
            "200.0 | 2.6 | 0.0 | 150016 |") in md
    davs = _summary_row(out, env_id="CubeBagClean-v5", method="davs", ee_birth="fixed")
    assert davs["runs"] == ["clean_fixcam_fixee/davs_seed0", "clean_fixcam_fixee/davs_seed1"]
    assert all(f.endswith("/eval.json") for f in davs["files"])  # the 100-episode ones


def test_an_evaluation_in_a_run_folder_of_another_policy_is_refused(tmp_path):
    runs = tmp_path / "runs"
    _run_config(runs / "ppo_seed0", "ppo", None, 0)
    _eval(runs / "ppo_seed0" / "eval.json", "davs", 1.0, 3, 1.0, 20.0, 100.0)
    with pytest.raises(ValueError, match=r"ppo_seed0/eval.json: evaluates a davs policy "
                                         r"\(seed 3, trained on None\), but its folder holds "
                                         r"the run of ppo seed 0 on CubeBagClean-v1"):
        build_report(runs, tmp_path / "out")


# ---------------------------------------------------------------------------- which evaluation
def _grid_run(d, final_steps, env="CubeBagClean-v3", seed=0, cam="fixed", ee="fixed"):
    """A run folder as a grid leaves it: config.json and, if ``final_steps``, final/."""
    from davs.envs.config import CubeBagConfig

    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text(json.dumps({
        "env_id": env, "method": "davs", "omega": 1.0, "seed": seed,
        "total_steps": final_steps or 512,
        "env": CubeBagConfig.for_env(env, camera_birth=cam, ee_birth=ee).to_dict()}))
    if final_steps is not None:
        (d / "final").mkdir()
        (d / "final" / "meta.json").write_text(json.dumps({"num_timesteps": final_steps,
                                                           "kind": "final"}))


def _eval_of(path, steps, successes, grid_file=None, env="CubeBagClean-v3", final=None,
             seed=0, cam="fixed", ee="fixed"):
    """An evaluation of the run's checkpoint at ``steps`` (``final/`` if ``final``, default
    at 512 steps, else ``checkpoints/step_*``): a success takes 20 actions, a failure 200."""
    final = steps == 512 if final is None else final
    ck = path.parent / ("final" if final else f"checkpoints/step_{steps:09d}")
    eps = [{"seed": i, "success": ok, "length": 20 if ok else 200,
            "reward": 100.0 if ok else 1.0, "discounted_return": 1.0, "sim_failure": None,
            "davs_fallback": 0} for i, ok in enumerate(successes)]
    n, k = len(eps), sum(successes)
    meta = {"env_id": env, "camera_birth": cam, "ee_birth": ee, "dynamics": "seen",
            "shape": "train", "method": "davs", "omega": 1.0, "train_seed": seed,
            "train_env_id": env, "checkpoint": str(ck), "num_timesteps": steps,
            "episodes": n}
    if grid_file is not None:
        meta["grid"] = {"evaluation": "seen", "file": grid_file}
    path.write_text(json.dumps({"meta": meta, "summary": {
        "episodes": n, "successes": k, "success_rate": k / n,
        "mean_length": sum(e["length"] for e in eps) / n,
        "mean_reward": sum(e["reward"] for e in eps) / n}, "episodes": eps}))


@pytest.mark.parametrize("grid_file", ["eval.json", None])
def test_tables_use_the_final_checkpoints_evaluation_not_one_of_an_earlier_step(tmp_path,
                                                                              grid_file):
    """eval.json of the final checkpoint (2 episodes) beside eval_quick.json of step 256
    (3 episodes): the tables reported step 256's, "the one with the most episodes". Also
    when eval.json is no plan's file (``davs train`` then ``davs evaluate``), so that the
    plan's file coming first does not hide which checkpoint counts."""
    runs = tmp_path / "runs"
    d = runs / "c" / "davs_seed0"
    _grid_run(d, 512)
    _eval_of(d / "eval.json", 512, [True, True], grid_file=grid_file)
    _eval_of(d / "eval_quick.json", 256, [False, False, False])
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "tables.md").read_text()
    assert _t1(md)["Seen", "w/ DAVS (ω=1)"][0] == "20.0 / 100.0 / 100 [1]"
    assert "200.0 / 1.0 / 0.0" not in md
    assert _summary_row(out, method="davs")["files"] == [str(d / "eval.json")]
    # runs.md: every row shows the step it evaluated; step 256's in a row of its own
    rows = [r for r in (out / "runs.md").read_text().splitlines() if r.startswith("| davs")]
    assert [r.split(" | ")[:5] for r in rows] == [
        ["| davs (ω=1)", "0", "c/davs_seed0", "512", "2"],
        ["| davs (ω=1)", "pooled", "1 run(s)", "512", "2"],
        ["| davs (ω=1)", "0", "c/davs_seed0", "256 (not final)", "3"]]


def test_the_plans_file_for_a_setting_is_preferred_then_the_most_episodes(tmp_path):
    runs = tmp_path / "runs"
    a, b = runs / "c" / "davs_seed0", runs / "d" / "davs_seed0"
    for d in (a, b):
        _grid_run(d, 512)
    # a: the grid's 2-episode eval.json and a 3-episode one of the same checkpoint
    _eval_of(a / "eval.json", 512, [True, True], grid_file="eval.json")
    _eval_of(a / "eval_more.json", 512, [False, False, False])
    # b: no file of a plan (an eval.json copied under another name is not one)
    _eval_of(b / "eval_copy.json", 512, [True, True], grid_file="eval.json")
    _eval_of(b / "eval_more.json", 512, [False, False, False])
    out = tmp_path / "out"
    build_report(runs, out)
    assert _summary_row(out, method="davs")["files"] == [str(a / "eval.json"),
                                                         str(b / "eval_more.json")]


def test_a_run_still_training_has_no_cell_only_its_runs_md_row(tmp_path):
    runs = tmp_path / "runs"
    d = runs / "c" / "davs_seed0"
    _grid_run(d, None)  # no final/ yet
    _eval_of(d / "eval_256.json", 256, [True])
    out = tmp_path / "out"
    build_report(runs, out)
    assert json.loads((out / "summary.json").read_text()) == []
    t1 = _t1((out / "tables.md").read_text())  # Table 1 empty: every entry but the paper's
    assert {tuple(v) for k, v in t1.items() if len(k) == 2} == {("–",) * 4}
    assert "| davs (ω=1) | 0 | c/davs_seed0 | 256 (not final) | 1 |" in \
        (out / "runs.md").read_text()


# ---------------------------------------------------------------------------- budgets
def test_a_cell_pooling_runs_of_different_budgets_is_marked_in_every_table(tmp_path):
    """Seeds trained for 640 and 256 steps were pooled into one cell without a word."""
    runs = tmp_path / "runs"
    for cam_ee in (("fixed", "fixed"), ("random", "random")):
        for seed, steps in ((0, 640), (1, 256)):
            d = runs / "_".join(cam_ee) / f"davs_seed{seed}"
            _grid_run(d, steps, seed=seed, cam=cam_ee[0], ee=cam_ee[1])
            _eval_of(d / "eval.json", steps, [True, seed == 0], final=True, seed=seed,
                     cam=cam_ee[0], ee=cam_ee[1])
    # a cell whose runs agree is not marked
    for seed in (0, 1):
        d = runs / "fixed_random" / f"davs_seed{seed}"
        _grid_run(d, 512, seed=seed, ee="random")
        _eval_of(d / "eval.json", 512, [True], seed=seed, ee="random")
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "tables.md").read_text()
    assert _t1(md)["Seen", "w/ DAVS (ω=1)"] == [
        "65.0 / 75.2 / 75 [2] †", "–", "20.0 / 100.0 / 100 [2]", "65.0 / 75.2 / 75 [2] †"]
    assert "† Seen, w/ DAVS (ω=1), Fix Cam, Fix EE: budgets differ: 256–640 steps." in md
    assert "† Seen, w/ DAVS (ω=1), Rand Cam, Rand EE: budgets differ: 256–640 steps." in md
    assert "Fix Cam, Rand EE: budgets" not in md
    assert _t2(md)["DAVS (ω=1)"][:2] == ["65.0 / 75.2 / 75 [2] †", "–"]  # Table 2
    assert "† DAVS (ω=1), CubeBagClean-v5: budgets differ: 256–640 steps." in md
    groups = [x for x in md.splitlines() if x.startswith("| CubeBagClean-v5 |")]
    assert sorted(x.rsplit(" | ", 1)[-1] for x in groups) == ["256–640 † |", "256–640 † |",
                                                              "512 |"]
    assert "† budgets differ: the row's runs trained different step counts" in md
    # summary.json carries each row's steps, run by run
    rows = {(a["camera_birth"], a["ee_birth"]): a
            for a in json.loads((out / "summary.json").read_text())}
    assert [(rows[k]["steps"], rows[k]["steps_differ"], rows[k]["train_seeds"]) for k in (
        ("fixed", "fixed"), ("fixed", "random"))] == [([640, 256], True, [0, 1]),
                                                     ([512, 512], False, [0, 1])]
    runs_md = (out / "runs.md").read_text()
    assert "| davs (ω=1) | pooled | 2 run(s) | 256–640 † | 4 |" in runs_md
    assert "| davs (ω=1) | pooled | 2 run(s) | 512 | 2 |" in runs_md
    assert runs_md.count("† davs (ω=1): budgets differ: 256–640 steps.") == 2


# ---------------------------------------------------------------------------- final steps, curves
def test_final_steps_is_the_final_checkpoints_step_count_not_the_last_episodes(tmp_path):
    """A 512-step run whose two workers each finished one 200-step episode (the episodes
    end at step 400) said "final steps 400"."""
    runs = tmp_path / "runs"
    d = _monitor(runs / "ppo_seed0", [(400, False, 1.0), (400, False, 2.0)])
    (d / "final").mkdir()
    (d / "final" / "meta.json").write_text(json.dumps({"num_timesteps": 512,
                                                       "kind": "final"}))
    _monitor(runs / "ppo_seed1", [(400, False, 1.0)], seed=1)  # still training: no final/
    _eval(runs / "ppo_seed0" / "eval.json", "ppo", None, 0, 0.0, 200.0, 1.0)
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "learning.md").read_text()
    assert "| ppo (w/o DAVS) | 0 | 512 | 400 | 2 | 0 | – |" in md
    assert "| ppo (w/o DAVS) | 1 | – | 400 | 1 | 0 | – |" in md
    by_seed = {r["seed"]: r for r in json.loads((out / "learning.json").read_text())["runs"]}
    assert (by_seed[0]["final_steps"], by_seed[0]["last_episode_step"]) == (512, 400)
    assert (by_seed[1]["final_steps"], by_seed[1]["last_episode_step"]) == (None, 400)


@pytest.mark.parametrize("x,label", [(0, "0"), (500, "500"), (1000, "1k"), (50_000, "50k"),
                                     (125_000, "125k"), (12_500, "12.5k"),
                                     (1_500_000, "1.5M")])
def test_steps_label(x, label):
    from davs.experiments.report import steps_label

    assert steps_label(x) == label


def _figure(runs, smooth):
    from davs.experiments import report

    (name, fig), = report.curve_figures(report.find_runs(runs), smooth)
    return name, fig


def test_curve_ticks_are_few_and_short_on_a_long_run(tmp_path):
    """The x labels of a 150 k-step run ran together ("125000150000")."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    _monitor(tmp_path / "runs" / "a", [((i + 1) * 1500, i > 50, float(i)) for i in range(100)])
    _, fig = _figure(tmp_path / "runs", 5)
    FigureCanvasAgg(fig).draw()
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        labels = [t.get_text() for t, x in zip(ax.get_xticklabels(), ax.get_xticks(),
                                                strict=True) if lo <= x <= hi]
        assert 2 <= len(labels) <= 7, labels
        assert all(lab.endswith("k") or lab == "0" for lab in labels), labels
        assert "150k" in labels or "140k" in labels, labels
    assert not any(ax.texts for ax in fig.axes)  # enough episodes: no note


def test_a_curve_from_too_few_episodes_says_so_on_the_figure(tmp_path):
    # what docs/learning.md's 512-step chain leaves: 2 workers, one episode each, both
    # ending at step 400
    runs = tmp_path / "runs"
    _monitor(runs / "a", [(400, False, 1.0), (400, False, 2.0)])
    _, fig = _figure(runs, 50)
    for ax in fig.axes:
        (text,) = ax.texts
        assert " ".join(text.get_text().split()) == (
            "few episodes, fewer than the 50-episode moving average: ppo (w/o DAVS) seed 0: 2")
        (line,) = ax.lines
        assert line.get_marker() == "o"  # one step: a point, not an invisible line
    # one episode: nothing to draw, and the figure says why instead of an empty plot
    one = tmp_path / "one"
    _monitor(one / "a", [(200, False, 1.0)], method="davs", omega=1.0, seed=4)
    _, fig = _figure(one, 50)
    for ax in fig.axes:
        assert not ax.lines
        assert [" ".join(t.get_text().split()) for t in ax.texts] == [
            "too few episodes to draw a curve (each run needs 2): davs (ω=1) seed 4: 1"]


# ---------------------------------------------------------------------------- the paper's tables
OK, FAIL = (True, 20, 100.0), (False, 200, 1.0)  # (success, length, reward) of an episode


def _ev(path, method, omega, seed, eps, env="CubeBagClean-v5", cam="fixed", ee="fixed",
        dynamics="seen", shape="train", shapes=None, seed_start=0):
    """An evaluation JSON of ``eps`` ((success, length, reward) each, on scenes
    ``seed_start`` onwards; ``shapes``: their unseen-shape indices) of a run trained on
    ``env``; a scripted policy's when ``seed`` is None."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [{"seed": seed_start + i, "success": ok, "length": n, "reward": r,
             "discounted_return": r / 2, "sim_failure": None, "davs_fallback": 0}
            for i, (ok, n, r) in enumerate(eps)]
    for r, k in zip(rows, shapes or (), strict=False):
        r["shape_index"] = k
    k = sum(r["success"] for r in rows)
    meta = {"env_id": env, "camera_birth": cam, "ee_birth": ee, "dynamics": dynamics,
            "shape": shape, "method": method, "omega": omega, "train_seed": seed,
            "train_env_id": None if seed is None else env, "episodes": len(rows)}
    path.write_text(json.dumps({"meta": meta, "summary": {
        "episodes": len(rows), "successes": k, "success_rate": k / len(rows),
        "mean_length": sum(r["length"] for r in rows) / len(rows),
        "mean_reward": sum(r["reward"] for r in rows) / len(rows)}, "episodes": rows}))


def test_table1_pools_the_runs_episodes_with_intervals_under_each_entry(tmp_path):
    runs = tmp_path / "runs"
    # Fix Cam, Rand EE, w/o DAVS: seed 0 one success in two, seed 1 two in two; pooled
    # 3 / 4, lengths 20, 200, 20, 20 (mean 65), rewards 100, 1, 100, 100 (mean 75.25)
    _ev(runs / "fr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK, FAIL], ee="random")
    _ev(runs / "fr" / "ppo_seed1" / "eval.json", "ppo", None, 1, [OK, OK], ee="random")
    # Rand Cam, Fix EE, w/ DAVS, new dynamics: one run, 1 / 3
    _ev(runs / "rf" / "davs_seed2" / "eval_newdyn.json", "davs", 1.0, 2, [FAIL, OK, FAIL],
        cam="random", dynamics="new")
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "tables.md").read_text()
    lo, hi = _wilson(3, 4)
    m, mlo, mhi = _t_ci([20.0, 200.0, 20.0, 20.0])
    r, rlo, rhi = _t_ci([100.0, 1.0, 100.0, 100.0])
    assert (m, r) == (65.0, 75.25)
    entry = (f"65.0 / 75.2 / 75 [2]<br>[{mlo:.1f}, {mhi:.1f}] / [{rlo:.1f}, {rhi:.1f}] / "
             f"[{100 * lo:.1f}, {100 * hi:.1f}]")
    assert f"| Seen | w/o DAVS | – | – | {entry} | – |" in md
    lo3, hi3 = _wilson(1, 3)
    m3, m3lo, m3hi = _t_ci([200.0, 20.0, 200.0])
    r3, r3lo, r3hi = _t_ci([1.0, 100.0, 1.0])
    assert (f"| New Dynamics | w/ DAVS (ω=1) | – | 140.0 / 34.0 / 33.3 [1]<br>[{m3lo:.1f}, "
            f"{m3hi:.1f}] / [{r3lo:.1f}, {r3hi:.1f}] / [{100 * lo3:.1f}, {100 * hi3:.1f}] | "
            f"– | – |") in md
    t1 = _t1(md)
    # every condition and method has its row and the paper's under it
    assert list(t1) == [row for c in ("Seen", "New Dynamics", "New Shapes")
                        for row in [(c, m, *p) for m in ("w/o DAVS", "w/ DAVS (ω=1)")
                                    for p in ((), ("paper",))] + [(c, "oracle")]]
    assert t1["Seen", "oracle"] == ["–"] * 4  # no oracle evaluation found
    assert t1["New Dynamics", "w/ DAVS (ω=1)", "paper"] == [
        "54.4 / 14565.6 / 91", "84.6 / 11541.6 / 73", "39.7 / 16035.9 / 94",
        "80.7 / 11943.3 / 66"]
    assert t1["New Shapes", "w/o DAVS"] == ["–"] * 4
    # per seed: each run apart, its seed in a column of its own
    assert _table_rows(md, "Table 1 per seed") == [
        ["Seen", "w/o DAVS", "0", "–", "–", "110.0 / 50.5 / 50", "–"],
        ["Seen", "w/o DAVS", "1", "–", "–", "20.0 / 100.0 / 100", "–"],
        ["New Dynamics", "w/ DAVS (ω=1)", "2", "–", "140.0 / 34.0 / 33.3", "–", "–"]]
    pooled = _summary_row(tmp_path / "out", method="ppo")["pooled"]
    assert (pooled["episodes"], pooled["successes"], pooled["runs"]) == (4, 3, 2)
    assert pooled["success_ci95"] == pytest.approx([lo, hi])


def test_table2_has_both_halves_the_total_each_rows_runs_and_the_paper_under_it(tmp_path):
    runs = tmp_path / "runs"
    clean = dict(cam="random", ee="random")
    obst = dict(cam="random", ee="random", env="CubeBagObst-v5")
    _ev(runs / "c" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK, OK, OK, FAIL], **clean)
    _ev(runs / "c" / "ppo_seed1" / "eval.json", "ppo", None, 1, [OK, FAIL, FAIL, FAIL],
        **clean)
    _ev(runs / "o" / "ppo_seed0" / "eval.json", "ppo", None, 0, [FAIL, FAIL, FAIL, FAIL],
        **obst)
    _ev(runs / "o" / "davs_w0.5_seed0" / "eval.json", "davs", 0.5, 0, [OK, OK], **obst)
    _ev(runs / "o" / "static_seed0" / "eval.json", "static", None, 0, [FAIL], **obst)
    _ev(runs / "fo" / "static_seed1" / "eval.json", "static", None, 1, [FAIL],
        env="CubeBagObst-v5", ee="random")
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "tables.md").read_text()
    t2 = _t2(md)
    # Clean: 4 / 8 pooled, reward (4 x 100 + 4 x 1) / 8; Obst 0 / 4; Total (50 + 0) / 2
    assert t2["w/o DAVS"] == ["110.0 / 50.5 / 50 [2]", "200.0 / 1.0 / 0 [1]", "25", "2 / 1"]
    assert t2["w/o DAVS", "paper"] == ["137.6 / 6248 / 36", "87.2 / 11539.5 / 65", "50.5", ""]
    # the paper's one Total that is not the mean of its two rates, shown as printed
    assert t2["DAVS (ω=0.5)", "paper"][2] == "71.5"
    assert ("The paper's Total for DAVS (ω=0.5) is 71.5 as printed; its two success rates "
            "give 70.5.") in md and md.count("as printed") == 1
    assert t2["DAVS (ω=0.5)"] == ["–", "20.0 / 100.0 / 100 [1]", "–", "– / 1"]
    assert list(k for k in t2 if isinstance(k, str)) == [
        "w/o DAVS", "DAVS (ω=0)", "DAVS (ω=0.5)", "DAVS (ω=1)", "VS", "static §", "oracle"]
    assert t2["static §"][:2] == ["–", "200.0 / 1.0 / 0 [1]"]
    assert "§ static: a static camera cannot succeed on CubeBagObst: by the probe's T4" in md
    assert ("*Assumption.* The paper does not state Table 2's births. Here both halves are "
            "**random camera, random EE**") in md
    assert "w/o DAVS 110.5 / 8958.9 / 49 in Table 1, 137.6 / 6248 / 36 in Table 2" in md
    # the static run on Obst's fixed/random cell is in the list of every group, marked
    assert ("| CubeBagObst-v5 | fixed | random | seen | train | default | static § | 1 |"
            in md)
    assert "static: a static camera cannot succeed" in (tmp_path / "out" / "runs.md").read_text()


def test_the_static_note_is_only_for_an_env_with_the_obstacle(tmp_path):
    runs = tmp_path / "runs"
    _ev(runs / "c" / "static_seed0" / "eval.json", "static", None, 0, [FAIL], ee="random")
    build_report(runs, tmp_path / "out")
    for name in ("tables.md", "runs.md"):
        assert "cannot succeed" not in (tmp_path / "out" / name).read_text()


# ---------------------------------------------------------------------------- DAVS against PPO
def _newcombe(k1, n1, k2, n2):
    """Newcombe's hybrid score interval of p1 - p2 (his method 10), from its formula."""
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = _wilson(k1, n1), _wilson(k2, n2)
    if k1 == 0:
        l1 = 0.0
    if k2 == n2:
        u2 = 1.0
    if k1 == n1:
        u1 = 1.0
    if k2 == 0:
        l2 = 0.0
    d = p1 - p2
    return d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), \
        d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def _welch(x, y):
    from scipy import stats

    vx = sum((v - sum(x) / len(x)) ** 2 for v in x) / (len(x) - 1) / len(x)
    vy = sum((v - sum(y) / len(y)) ** 2 for v in y) / (len(y) - 1) / len(y)
    df = (vx + vy) ** 2 / (vx ** 2 / (len(x) - 1) + vy ** 2 / (len(y) - 1))
    d = sum(x) / len(x) - sum(y) / len(y)
    h = stats.t.ppf(0.975, df) * math.sqrt(vx + vy)
    return d, d - h, d + h


def test_davs_against_ppo_per_cell_per_seed_and_seed_to_seed(tmp_path):
    runs = tmp_path / "runs"
    fr = dict(ee="random")
    # Fix Cam, Rand EE: DAVS seed 0 2/2, seed 1 1/2; PPO seed 0 0/2, seed 1 1/2
    _ev(runs / "fr" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK, OK], **fr)
    _ev(runs / "fr" / "davs_seed1" / "eval.json", "davs", 1.0, 1, [OK, FAIL], **fr)
    _ev(runs / "fr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [FAIL, FAIL], **fr)
    _ev(runs / "fr" / "ppo_seed1" / "eval.json", "ppo", None, 1, [OK, FAIL], **fr)
    # CubeBagObst random/random: DAVS 0/2, PPO 2/2 (seed 0 each)
    ob = dict(env="CubeBagObst-v5", cam="random", ee="random")
    _ev(runs / "o" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [FAIL, FAIL], **ob)
    _ev(runs / "o" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK, OK], **ob)
    # a cell with PPO alone has no comparison
    _ev(runs / "ff" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK, OK])
    res = build_report(runs, tmp_path / "out")
    diffs = json.loads(Path(res["comparison_json"]).read_text())
    assert [(d["cell"][0], d["cell"][2], d["cell"][3]) for d in diffs] == [
        ("CubeBagClean-v5", "fixed", "random"), ("CubeBagObst-v5", "random", "random")]
    fr_d, ob_d = diffs
    # pooled: DAVS 3/4 against PPO 1/4; lengths 20, 20, 20, 200 against 200, 200, 20, 200
    assert (fr_d["davs"], fr_d["ppo"]) == ([3, 4], [1, 4])
    d, lo, hi = _newcombe(3, 4, 1, 4)
    assert fr_d["success_diff"] == pytest.approx(0.5)
    assert fr_d["success_diff_ci95"] == pytest.approx([lo, hi])
    ld, llo, lhi = _welch([20, 20, 20, 200], [200, 200, 20, 200])
    assert ld == -90.0 and fr_d["length_diff"] == pytest.approx(-90.0)
    assert fr_d["length_diff_ci95"] == pytest.approx([llo, lhi])
    # seed by seed: seed 0 +100 points, seed 1 0
    s0, s1 = fr_d["per_seed"]
    assert (s0["seed"], s0["davs"], s0["ppo"], s0["success_diff"]) == (0, [2, 2], [0, 2], 1.0)
    assert s0["success_diff_ci95"] == pytest.approx(list(_newcombe(2, 2, 0, 2)[1:]))
    assert (s1["seed"], s1["davs"], s1["ppo"], s1["success_diff"]) == (1, [1, 2], [1, 2], 0.0)
    # seed to seed: rates (1, 0.5) and (0, 0.5); Welch over 2 + 2 seeds has df 2
    assert (fr_d["davs_seed_rates"], fr_d["ppo_seed_rates"]) == ([1.0, 0.5], [0.0, 0.5])
    from scipy import stats
    h = stats.t.ppf(0.975, 2) * math.sqrt(0.125)
    assert fr_d["seed_level_diff"] == pytest.approx(0.5)
    assert fr_d["seed_level_ci95"] == pytest.approx([0.5 - h, 0.5 + h])
    assert _welch([1.0, 0.5], [0.0, 0.5]) == pytest.approx((0.5, 0.5 - h, 0.5 + h))
    # the paper: Table 1 Seen, Fix Cam, Rand EE 95 - 23; Table 2's Obst 75 - 65
    assert fr_d["paper_diffs"] == [["Table 1", 72.0]]
    assert ob_d["paper_diffs"] == [["Table 2", 10.0]]
    assert fr_d["verdict"] == "no difference shown" and ob_d["verdict"] == "PPO ahead"
    md = Path(res["comparison"]).read_text()
    assert (f"| CubeBagClean-v5 | Seen | Fix Cam, Rand EE | – | 3/4 | 1/4 | +50.0 "
            f"[{_signed(lo)}, {_signed(hi)}] | −90.0 [{_signed(llo / 100)}, "
            f"{_signed(lhi / 100)}] | no difference shown (+50.0 points); paper (Table 1) "
            f"+72.0 points: agrees: the paper's difference lies in our interval |") in md
    assert ("| CubeBagObst-v5 | Seen | Rand Cam, Rand EE | – | 0/2 | 2/2 | −100.0 [" in md
            and "PPO ahead (−100.0 points); paper (Table 2) +10.0 points: differs from the "
                "paper |" in md)
    assert "| CubeBagClean-v5 | Seen | Fix Cam, Rand EE | 0 | 2/2 | 0/2 | +100.0 [" in md
    assert (f"| CubeBagClean-v5 | Seen | Fix Cam, Rand EE | 100, 50 | 35.4 | 0, 50 | 35.4 | "
            f"+50.0 [{_signed(0.5 - h)}, {_signed(0.5 + h)}] |") in md
    assert "| CubeBagObst-v5 | Seen | Rand Cam, Rand EE | 0 | – | 100 | – | – |" in md
    assert "only a weak test" in md


def _signed(x):
    return f"{100 * x:+.1f}".replace("-", "−")


def test_a_seed_level_interval_of_no_width_reads_no_spread():
    """Every seed agreeing (100, 100, 100 against 0, 0, 0) gave "+100.0 [+100.0, +100.0]",
    which reads as certainty; a spread of seeds keeps its interval."""
    from types import SimpleNamespace

    from davs.experiments.report import _seed_level_cell
    agree = SimpleNamespace(seed_level_diff=1.0, seed_level_ci95=(1.0, 1.0))
    assert _seed_level_cell(agree) == "+100.0 (no spread: every seed of each method agrees)"
    spread = SimpleNamespace(seed_level_diff=0.5, seed_level_ci95=(-0.25, 1.25))
    assert _seed_level_cell(spread) == "+50.0 [−25.0, +125.0]"
    assert _seed_level_cell(SimpleNamespace(seed_level_diff=None, seed_level_ci95=None)) == "–"


def test_a_comparison_whose_runs_trained_different_step_counts_is_marked(tmp_path):
    """comparison.md pooled DAVS seeds of 640 and 256 steps against PPO without a word."""
    runs = tmp_path / "runs"
    for cell, ee, budgets in (("ff", "fixed", {"davs": (640, 256), "ppo": (640, 640)}),
                              ("fr", "random", {"davs": (512, 512), "ppo": (512, 512)})):
        for method, steps in budgets.items():
            for seed, n in enumerate(steps):
                p = runs / cell / f"{method}_seed{seed}" / "eval.json"
                _ev(p, method, 1.0 if method == "davs" else None, seed, [OK, FAIL], ee=ee)
                d = json.loads(p.read_text())
                d["meta"]["num_timesteps"] = n
                p.write_text(json.dumps(d))
    res = build_report(runs, tmp_path / "out")
    md = Path(res["comparison"]).read_text()
    rows = [x for x in md.splitlines() if x.startswith("| CubeBagClean-v5")]
    assert [x.split(" | ")[:3] for x in rows] == [
        ["| CubeBagClean-v5 †", "Seen", "Fix Cam, Fix EE"],
        ["| CubeBagClean-v5", "Seen", "Fix Cam, Rand EE"]] + [
        ["| CubeBagClean-v5 †", "Seen", "Fix Cam, Fix EE"]] * 2 + [
        ["| CubeBagClean-v5", "Seen", "Fix Cam, Rand EE"]] * 2 + [
        ["| CubeBagClean-v5 †", "Seen", "Fix Cam, Fix EE"],
        ["| CubeBagClean-v5", "Seen", "Fix Cam, Rand EE"]]
    assert ("† CubeBagClean-v5, Seen, Fix Cam, Fix EE: budgets differ: 256–640 steps (DAVS "
            "256–640, PPO 640).") in md
    assert "Fix Cam, Rand EE: budgets" not in md
    diffs = json.loads(Path(res["comparison_json"]).read_text())
    assert [(d["davs_steps"], d["ppo_steps"]) for d in diffs] == [
        ([640, 256], [640, 640]), ([512, 512], [512, 512])]


# ---------------------------------------------------------------------------- the probe's T6
def _probe(path, env, cells, episodes=20):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"summary": {"env_id": env, "episodes": episodes,
                                            "t6_blind_replay_success_by_cell": cells},
                                "per_scene": {}}))
    return path


def test_t6_stands_beside_each_cell_and_marks_the_cells_that_test_exploration(tmp_path):
    runs = tmp_path / "runs"
    _ev(runs / "rr" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK], cam="random",
        ee="random")
    _ev(runs / "rr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [FAIL], cam="random",
        ee="random")
    # every cell its own value; 0.5 exactly is not "most scenes"
    clean = _probe(tmp_path / "probe" / "clean.json", "CubeBagClean-v4",
                   {"fixcam_fixee": 0.9, "randcam_fixee": 0.2, "fixcam_randee": 0.5,
                    "randcam_randee": 0.55})
    obst = _probe(tmp_path / "probe" / "obst.json", "CubeBagObst-v5",
                  {"fixcam_fixee": 0.0, "randcam_fixee": 0.0, "fixcam_randee": 0.0,
                   "randcam_randee": 0.15}, episodes=None)
    out = tmp_path / "out"
    assert main(["report", "--runs", str(runs), "--out", str(out), "--probe", str(clean),
                 "--probe", str(obst)]) == 0
    md = (out / "tables.md").read_text()
    # CubeBagClean-v4 is CubeBagClean-v5's task: its probe stands in v5's table
    assert _t1(md)["T6", "probe"] == ["0.90 ‡", "0.20", "0.50", "0.55 ‡"]
    assert _t2(md)["T6 (probe)"] == ["0.55 ‡", "0.15", "", ""]
    assert (f"from `{clean}` (CubeBagClean-v4, 20 scenes); ‡ marks a cell where it is above "
            f"0.5: blind replay succeeds in most scenes: the cell tests exploration, not "
            f"perception.") in md
    assert f"`{obst}` (CubeBagObst-v5)" in md
    comp = (out / "comparison.md").read_text()
    row = next(ln for ln in comp.splitlines() if ln.startswith("| CubeBagClean-v5 | Seen |"))
    assert row.startswith("| CubeBagClean-v5 | Seen | Rand Cam, Rand EE | 0.55 ‡ | 1/1 | 0/1 |")
    assert row.endswith("; T6 0.55, blind replay succeeds in most scenes: the cell tests "
                        "exploration, not perception |")
    assert json.loads((out / "comparison.json").read_text())[0]["t6"] == 0.55
    # without --probe: no T6 row
    build_report(runs, tmp_path / "bare")
    assert ("T6", "probe") not in _t1((tmp_path / "bare" / "tables.md").read_text())


def test_the_committed_clean_v5_probe_reads(tmp_path):
    from davs.experiments.report import read_probe

    pr = read_probe(Path(__file__).resolve().parents[1] / "docs" / "probe"
                    / "CubeBagClean-v5_t6_l5.json")
    assert (pr.env_id, pr.task, pr.episodes) == ("CubeBagClean-v5", "CubeBagClean-v5", 20)
    assert pr.t6_by_cell == {("fixed", "fixed"): 1.0, ("random", "fixed"): 0.35,
                             ("fixed", "random"): 1.0, ("random", "random"): 0.3}


@pytest.mark.parametrize("doc,message", [
    ({"summary": {"env_id": "CubeBagObst-v4", "t6_blind_replay_success": 0.15}},
     "summary.t6_blind_replay_success_by_cell must be an object of the four birth cells"),
    ({"summary": {"env_id": "CubeBagClean-v5", "t6_blind_replay_success_by_cell": {
        "fixcam_fixee": 1.0, "randcam_fixee": 0.3, "fixcam_randee": 1.0}}},
     "summary.t6_blind_replay_success_by_cell lacks 'randcam_randee'"),
    ({"summary": {"env_id": "CubeBagClean-v5", "t6_blind_replay_success_by_cell": {
        "fixcam_fixee": 1.5, "randcam_fixee": 0.3, "fixcam_randee": 1.0,
        "randcam_randee": 0.1}}},
     "summary.t6_blind_replay_success_by_cell.fixcam_fixee must be a number in [0, 1], "
     "got 1.5"),
    ({"summary": {"env_id": "CubeBagNone-v9"}}, "summary.env_id 'CubeBagNone-v9' is not an"),
    ({"t6": 1}, "no summary object"),
])
def test_a_bad_probe_is_one_line_exit_2(tmp_path, capsys, doc, message):
    runs = tmp_path / "runs"
    _ev(runs / "a" / "eval.json", "ppo", None, 0, [OK])
    bad = tmp_path / "probe.json"
    bad.write_text(json.dumps(doc))
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out"), "--probe",
                 str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and message in err[0] and str(bad) in err[0], err
    assert not (tmp_path / "out").exists()


def test_two_probes_of_one_task_are_refused(tmp_path, capsys):
    runs = tmp_path / "runs"
    _ev(runs / "a" / "eval.json", "ppo", None, 0, [OK])
    cells = {"fixcam_fixee": 1.0, "randcam_fixee": 0.3, "fixcam_randee": 1.0,
             "randcam_randee": 0.1}
    a = _probe(tmp_path / "a.json", "CubeBagClean-v3", cells)
    b = _probe(tmp_path / "b.json", "CubeBagClean-v5", cells)
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out"),
                 "--probe", str(a), "--probe", str(b)]) == 2
    assert capsys.readouterr().err == (f"davs report: error: --probe {b} and {a} are both "
                                       f"probes of CubeBagClean-v5: give one\n")


# ---------------------------------------------------------------------------- oracle, shapes
def test_an_oracle_row_under_each_condition_from_the_matching_evaluation(tmp_path):
    runs = tmp_path / "runs"
    _ev(runs / "fr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK], ee="random")
    # the oracle on Fix Cam, Rand EE, new dynamics: a 3-scene evaluation (2 of 3, lengths
    # 20, 200, 20) beside a 2-scene trace of the same scenes; the larger one is shown
    _ev(runs / "oracle" / "fr_newdyn.json", "oracle", None, None, [OK, FAIL, OK],
        ee="random", dynamics="new")
    _ev(runs / "oracle" / "fr_newdyn_trace.json", "oracle", None, None, [OK, OK],
        ee="random", dynamics="new")
    # on Rand Cam, Rand EE of each env of Table 2: 1 / 1 (Clean), 0 / 2 (Obst)
    _ev(runs / "oracle" / "rr.json", "oracle", None, None, [OK], cam="random", ee="random")
    _ev(runs / "oracle" / "rr_obst.json", "oracle", None, None, [FAIL, FAIL],
        env="CubeBagObst-v5", cam="random", ee="random")
    build_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "tables.md").read_text()
    t1 = _t1(md)
    lo, hi = _wilson(2, 3)
    m, mlo, mhi = _t_ci([20.0, 200.0, 20.0])
    assert t1["New Dynamics", "oracle"] == [
        "–", "–", f"success 66.7 % [{100 * lo:.1f}, {100 * hi:.1f}], length 80.0 "
                  f"[{mlo:.1f}, {mhi:.1f}] (3 scenes)", "–"]
    assert t1["Seen", "oracle"] == ["–", "–", "–", "success 100 % [20.7, 100], length 20.0 "
                                                  "(1 scene)"]
    assert t1["New Shapes", "oracle"] == ["–"] * 4
    lo0, hi0 = _wilson(0, 2)
    assert _t2(md)["oracle"] == [
        "success 100 % [20.7, 100], length 20.0 (1 scene)",
        f"success 0 % [0, {100 * hi0:.1f}], length 200.0 [200.0, 200.0] (2 scenes)", "", ""]
    assert "it shows that the setting is solvable" in md
    assert lo0 == pytest.approx(0.0, abs=1e-12)


def test_a_scripted_policys_scenes_count_once_in_every_pooled_figure(tmp_path):
    """A 2-scene trace of the oracle beside its 3-scene evaluation of the same scenes is no
    second run: runs.md's pooled row, the all-groups table and summary.json show the 3
    scenes alone (before, 5 episodes; and the mean of the two files' means). Scenes that
    no other file holds do count: 3 more, on scenes 10-12."""
    runs = tmp_path / "runs"
    _ev(runs / "oracle" / "ff.json", "oracle", None, None, [OK, FAIL, OK])
    _ev(runs / "trace" / "oracle_eval20.json", "oracle", None, None, [OK, OK])
    build_report(runs, tmp_path / "out")
    (g,) = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert (g["episodes"], g["n_seeds"], g["files"]) == (3, 1, [str(runs / "oracle/ff.json")])
    assert g["mean_length"] == pytest.approx(80.0) == g["pooled"]["mean_length"]
    assert g["pooled"]["episodes"] == 3 and g["success_rate"] == pytest.approx(2 / 3)
    md = (tmp_path / "out" / "tables.md").read_text()
    assert ("| CubeBagClean-v5 | fixed | fixed | seen | train | default | oracle | – | 3 | "
            "80.0 | 67.0 | 66.7 | – |") in md
    runs_md = (tmp_path / "out" / "runs.md").read_text()
    assert "| oracle | pooled | 1 run(s) | – | 3 | 80.0 " in runs_md
    _ev(runs / "oracle" / "ff_more.json", "oracle", None, None, [OK], seed_start=10)
    build_report(runs, tmp_path / "out2")
    (g,) = json.loads((tmp_path / "out2" / "summary.json").read_text())
    assert (g["episodes"], g["n_seeds"]) == (4, 2)
    assert sorted(g["files"]) == [str(runs / "oracle/ff.json"), str(runs / "oracle/ff_more.json")]
    # pooled over the 4 scenes (3 of 4, lengths 20, 200, 20, 20), also in Table 1's oracle row
    assert g["pooled"]["mean_length"] == pytest.approx(65.0)
    assert g["pooled"]["success_rate"] == pytest.approx(0.75)
    md2 = (tmp_path / "out2" / "tables.md").read_text()
    assert _t1(md2)["Seen", "oracle"][0].startswith("success 75 % [") and "(4 scenes)" in md2
    # the all-groups row: means over the two files (lengths 80 and 20, rates 2/3 and 1, every
    # file weighing the same), and the files' sample spread
    sd = math.sqrt(((2 / 3 - 5 / 6) ** 2 + (1 - 5 / 6) ** 2) / (2 - 1))
    assert g["success_rate_std"] == pytest.approx(sd) and g["mean_length"] == 50.0
    assert f"| oracle | –,– | 4 | 50.0 | 83.5 | 83.3 ± {100 * sd:.1f} | – |" in md2


def test_a_scripted_evaluation_without_episode_rows_is_placed_by_its_seed_start(tmp_path):
    """Without per-episode rows, an evaluation's scenes are ``seed_start`` and its count:
    a 2-scene file from scene 0 repeats the 3-scene one, a file from scene 5 does not."""
    runs = tmp_path / "runs"
    for name, start, eps in [("a", 0, [OK, FAIL, OK]), ("b", 0, [OK, OK]), ("c", 5, [OK])]:
        f = runs / "oracle" / f"{name}.json"
        _ev(f, "oracle", None, None, eps)
        d = json.loads(f.read_text())
        d["meta"]["seed_start"] = start
        del d["episodes"]
        f.write_text(json.dumps(d))
    build_report(runs, tmp_path / "out")
    (g,) = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert sorted(Path(f).name for f in g["files"]) == ["a.json", "c.json"]
    assert g["episodes"] == 4


def test_shapes_md_names_the_shapes_a_policy_or_the_oracle_fails_on(tmp_path):
    from davs.experiments.report import shape_name

    assert shape_name(0) == "0 (h×0.50, d×0.50)"
    assert shape_name(7) == "7 (h×0.64, d×0.64)"  # row 1 (height), column 1 (depth)
    assert shape_name(11) == "11 (h×0.64, d×1.20)"
    assert shape_name(35) == "35 (h×1.20, d×1.20)"
    runs = tmp_path / "runs"
    us = dict(ee="random", shape="unseen")
    # davs seed 0: shape 7 fails once of 2, shape 3 succeeds; seed 1: shape 7 fails, 11 too
    _ev(runs / "fr" / "davs_seed0" / "eval_unseen.json", "davs", 1.0, 0, [OK, FAIL, OK],
        shapes=[7, 7, 3], **us)
    _ev(runs / "fr" / "davs_seed1" / "eval_unseen.json", "davs", 1.0, 1, [FAIL, FAIL],
        shapes=[7, 11], **us)
    _ev(runs / "oracle" / "fr_unseen.json", "oracle", None, None, [OK, FAIL],
        shapes=[3, 35], **us)
    # an older evaluation without shape indices still reads
    _ev(runs / "fr" / "ppo_seed0" / "eval_unseen.json", "ppo", None, 0, [OK, OK], **us)
    res = build_report(runs, tmp_path / "out")
    md = Path(res["shapes"]).read_text()
    rows = [r for r in md.splitlines() if r.startswith("| ")
            and not r.startswith(("| policy", "| ---"))]
    assert rows == [
        "| ppo (w/o DAVS) | 1 | 2 | 0 | 0 | – | – |",
        "| davs (ω=1) | 2 | 5 | 5 | 3 | 7 (h×0.64, d×0.64): 1/3; 11 (h×0.64, d×1.20): 0/1 | "
        "11 |",
        "| oracle | 1 | 2 | 2 | 2 | 35 (h×1.20, d×1.20): 0/1 | 35 |"]
    js = {r["key"]["method"]: r for r in json.loads(Path(res["shapes_json"]).read_text())}
    assert js["davs"]["per_shape"] == {"3": [1, 1], "7": [1, 3], "11": [0, 1]}
    assert (js["davs"]["failed"], js["davs"]["never"]) == ([7, 11], [11])
    # Table 1's new-shapes row pools all of them as before
    assert _t1((tmp_path / "out" / "tables.md").read_text())["New Shapes", "w/ DAVS (ω=1)"][2] \
        == "128.0 / 40.6 / 40 [2]"  # lengths 20, 200, 20, 200, 200


def test_a_mistyped_shape_index_is_named(tmp_path):
    runs = tmp_path / "runs"
    _ev(runs / "a" / "eval.json", "ppo", None, 0, [OK, OK], shapes=[3, "x"])
    with pytest.raises(ValueError, match=r"episodes\[1\]\.shape_index must be an integer >= 0 "
                                         r"or null, got \"x\""):
        build_report(runs, tmp_path / "out")


# ---------------------------------------------------------------------------- curves, extension
def _finish(d, steps=20_000):
    """Give run folder ``d`` a whole final checkpoint at ``steps`` (what run_finished
    reads: meta.json with the run's config, and a model.zip that is a whole zip)."""
    import zipfile

    from davs.experiments.config import TrainConfig

    (d / "final").mkdir()
    (d / "final" / "meta.json").write_text(json.dumps({
        "num_timesteps": steps, "kind": "final", "config": TrainConfig().to_dict()}))
    with zipfile.ZipFile(d / "final" / "model.zip", "w") as z:
        z.writestr("data", "{}")


def _births(d, cam, ee="fixed"):
    cfg = json.loads((d / "config.json").read_text())
    cfg["env"].update(camera_birth=cam, ee_birth=ee)
    (d / "config.json").write_text(json.dumps(cfg))


def test_curves_draw_every_method_of_the_cell_each_omega_apart(tmp_path):
    runs = tmp_path / "runs"
    for name, method, omega in (("vs", "vs", None), ("d1", "davs", 1.0), ("d0", "davs", 0.0),
                                ("ppo", "ppo", None), ("d05", "davs", 0.5)):
        _run(runs / name, method, omega, 0)
    _run(runs / "ppo1", "ppo", None, 1)
    _, fig = _figure(runs, 5)
    for ax in fig.axes:
        assert len(ax.lines) == 5
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["w/o DAVS (n=2)", "DAVS (ω=0) (n=1)", "DAVS (ω=0.5) (n=1)",
                      "DAVS (ω=1) (n=1)", "VS (n=1)"]


def test_the_extension_rule_per_cell(tmp_path):
    up = _two_windows(lambda i: False, lambda i: True, lambda i: 0.0, lambda i: 0.0)
    flat = _two_windows(lambda i: i % 2 == 0, lambda i: i % 2 == 0,
                        lambda i: 3.0 * (i % 2), lambda i: 3.0 * (i % 2))
    ret_up = _two_windows(lambda i: i % 2 == 0, lambda i: i % 2 == 0,
                          lambda i: 2.0 * (i % 2), lambda i: 10.0 + 2.0 * (i % 2))
    runs = tmp_path / "runs"
    # fixed/fixed: every run finished, davs seed 3's success rose 0 -> 100 %: fires
    for name, rows, method, omega, seed in (("a_ppo", flat, "ppo", None, 0),
                                            ("a_davs", up, "davs", 1.0, 3)):
        _finish(_monitor(runs / name, rows, method, omega, seed))
    # random/fixed: finished, only the return rose: the rule reads success alone
    _finish(_monitor(runs / "b_ppo", ret_up, seed=1))
    _births(runs / "b_ppo", "random")
    # fixed/random: one run rose, the other is still training: not decided yet
    _finish(_monitor(runs / "c_davs", up, "davs", 1.0, 2))
    _monitor(runs / "c_ppo", flat, seed=2)
    for name in ("c_davs", "c_ppo"):
        _births(runs / name, "fixed", "random")
    _ev(runs / "a_ppo" / "eval.json", "ppo", None, 0, [OK], env="CubeBagClean-v1")
    out = tmp_path / "out"
    build_report(runs, out)
    md = (out / "learning.md").read_text()
    j = json.loads((out / "learning.json").read_text())
    ext = {(c["camera_birth"], c["ee_birth"]): c["extension"] for c in j["cells"]}
    gap = Z95 ** 2 / (20 + Z95 ** 2)  # Newcombe's lower bound of 20/20 - 0/20 is 1 - sqrt 2 gap
    assert ext["fixed", "fixed"]["fires"] is True
    assert ext["fixed", "fixed"]["by"] == [str(runs / "a_davs")]
    lo = f"{100 * (1 - math.sqrt(2) * gap):+.1f}"
    assert (f"**fires: davs (ω=1) seed 3 (+100.0 [{lo}, +100.0] points); every run of this "
            f"cell continues to the extended budget**") in md
    assert ext["random", "fixed"]["fires"] is False
    assert ("**does not fire: no run's lower bound is above 0**. It reads the 1 run(s) found "
            "here: a run of the plan that has not started is not one of them") in md
    assert [r["improvement"]["verdict"] for r in j["runs"] if r["seed"] == 1] == [True]
    assert ext["fixed", "random"]["fires"] is None
    assert ext["fixed", "random"]["unfinished"] == [str(runs / "c_ppo")]
    assert (f"**not decided yet: 1 of 2 run(s) have not finished (ppo (w/o DAVS) seed 2); "
            f"above 0 already: davs (ω=1) seed 2 (+100.0 [{lo}, +100.0] points)**") in md
    assert {r["run"]: r["finished"] for r in j["runs"]}[str(runs / "c_ppo")] is False


def test_an_extended_cell_spends_the_rule_and_its_50k_evaluations_stay_apart(tmp_path):
    """After the one extension the rule read "fires" again at 100 k, and a kept 50 k
    evaluation must not be pooled with the 100 k one."""
    up = _two_windows(lambda i: False, lambda i: True, lambda i: 0.0, lambda i: 0.0)
    runs = tmp_path / "runs"
    d = _monitor(runs / "a_davs", up, "davs", 1.0, 3)
    _finish(d, steps=100_000)
    (d / "final_50k").mkdir()  # what keep_final_before_extension leaves
    _ev(d / "eval.json", "davs", 1.0, 3, [OK, OK], env="CubeBagClean-v1")
    _ev(d / "eval_50k.json", "davs", 1.0, 3, [FAIL, FAIL], env="CubeBagClean-v1")
    _steps(d / "eval.json", 100_000)
    _steps(d / "eval_50k.json", 50_176)
    _finish(_monitor(runs / "a_ppo", up, seed=0), steps=100_000)  # not extended itself
    out = tmp_path / "out"
    build_report(runs, out)
    j = json.loads((out / "learning.json").read_text())
    (ext,) = [c["extension"] for c in j["cells"]]
    assert ext["fires"] is False and ext["extended"] == [str(d)]
    assert {r["run"]: r["extended_from"] for r in j["runs"]} == {
        str(d): ["final_50k"], str(runs / "a_ppo"): []}
    md = (out / "learning.md").read_text()
    assert ("**spent: the cell was extended once already (1 of 2 run(s) keep final_50k/), "
            "and the rule allows no other extension (above 0 at this budget: ppo (w/o DAVS) "
            "seed 0 (+100.0") in md
    # the tables read the 100 k evaluation; runs.md lists the 50 k one apart
    runs_md = (out / "runs.md").read_text()
    assert "| 50176 (not final) |" in runs_md
    (g,) = [x for x in json.loads((out / "summary.json").read_text())
            if x["method"] == "davs"]
    assert (g["episodes"], g["success_rate"]) == (2, 1.0)


# ---------------------------------------------------------------------------- budget check
def _steps(path, n):
    d = json.loads(path.read_text())
    d["meta"]["num_timesteps"] = n
    path.write_text(json.dumps(d))


def test_compare_sets_the_cells_of_two_runs_folders_side_by_side(tmp_path, capsys):
    new, old = tmp_path / "v5", tmp_path / "v3"
    fr = dict(ee="random")
    # fixed/fixed DAVS: 50 k 3 / 4 against 150 k 4 / 4: intervals overlap, agree
    _ev(new / "ff" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK, OK, OK, FAIL])
    _ev(old / "ff" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK] * 4,
        env="CubeBagClean-v3")
    # fixed/random PPO: 0 / 20 against 20 / 20: apart
    _ev(new / "fr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [FAIL] * 20, **fr)
    _ev(old / "fr" / "ppo_seed0" / "eval.json", "ppo", None, 0, [OK] * 20, **fr)
    for p, n in ((new / "ff" / "davs_seed0" / "eval.json", 50_000),
                 (old / "ff" / "davs_seed0" / "eval.json", 150_016)):
        _steps(p, n)
    # in one folder only: not compared; the oracle is not a policy of either budget
    _ev(new / "rr" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK], cam="random",
        ee="random")
    _ev(new / "oracle.json", "oracle", None, None, [OK])
    _ev(old / "oracle.json", "oracle", None, None, [OK])
    out = tmp_path / "out"
    assert main(["report", "--runs", str(new), "--out", str(out), "--compare", str(old)]) == 0
    assert f"wrote compare: {out / 'compare.md'}" in capsys.readouterr().out
    rows = json.loads((out / "compare.json").read_text())
    assert [(r["key"]["method"], r["key"]["ee_birth"]) for r in rows] == [
        ("davs", "fixed"), ("ppo", "random")]
    ff, fr_ = rows
    assert (ff["this"]["steps"], ff["other"]["steps"]) == ([50_000], [150_016])
    assert (ff["this"]["successes"], ff["other"]["successes"]) == (3, 4)
    assert (ff["success_overlap"], ff["length_overlap"]) == (True, True)
    d, lo, hi = _newcombe(3, 4, 4, 4)
    assert ff["success_diff"]["diff"] == pytest.approx(-0.25)
    assert ff["success_diff"]["ci95"] == pytest.approx([lo, hi])
    assert ff["success_diff"]["agree"] is True
    assert fr_["success_overlap"] is False and fr_["success_diff"]["agree"] is False
    assert fr_["success_diff"]["diff"] == -1.0
    # 200 each against 20 each: zero-width intervals, apart
    assert fr_["length_overlap"] is False
    md = (out / "compare.md").read_text()
    assert md.startswith(f"# Budget check: `{new}` against `{old}`")
    lo1, hi1 = _wilson(3, 4)
    m, mlo, mhi = _t_ci([20.0, 20.0, 20.0, 200.0])
    assert (f"| CubeBagClean-v5 | Seen | Fix Cam, Fix EE | DAVS (ω=1) | 50000 | 75 % "
            f"[{100 * lo1:.1f}, {100 * hi1:.1f}] | 65.0 [{mlo:.1f}, {mhi:.1f}] | 150016 | "
            f"100 % [{f'{100 * _wilson(4, 4)[0]:.1f}'.removesuffix('.0')}, 100] | 20.0 "
            f"[20.0, 20.0] | yes | yes | "
            f"−25.0 [{_signed(lo)}, {_signed(hi)}] | yes |") in md
    assert "| CubeBagClean-v5 | Seen | Fix Cam, Rand EE | w/o DAVS | – | 0 % [0, " in md
    d1, lo1, hi1 = _newcombe(0, 20, 20, 20)
    assert md.rstrip().endswith(f"| **no** | **no** | −100.0 [{_signed(lo1)}, {_signed(hi1)}] "
                                f"| **no** |")


def test_compare_explains_its_dagger_when_a_sides_runs_differ_in_steps(tmp_path):
    new, old = tmp_path / "v5", tmp_path / "v3"
    _ev(new / "ff" / "davs_seed0" / "eval.json", "davs", 1.0, 0, [OK, FAIL])
    _steps(new / "ff" / "davs_seed0" / "eval.json", 50_000)
    for seed, n in ((0, 150_016), (1, 100_000)):
        p = old / "ff" / f"davs_seed{seed}" / "eval.json"
        _ev(p, "davs", 1.0, seed, [OK, OK], env="CubeBagClean-v3")
        _steps(p, n)
    out = tmp_path / "out"
    assert main(["report", "--runs", str(new), "--out", str(out), "--compare", str(old)]) == 0
    md = (out / "compare.md").read_text()
    assert "| 100000–150016 † |" in md
    assert md.rstrip().endswith("† budgets differ: the side's runs trained different step "
                                "counts (the range is shown).")


@pytest.mark.parametrize("make,message", [
    (lambda p: None, "--compare {p} is not a directory"),
    (lambda p: p.mkdir(), "--compare {p}: no evaluation there to compare with"),
])
def test_a_bad_compare_folder_is_one_line_exit_2(tmp_path, capsys, make, message):
    runs = tmp_path / "runs"
    _ev(runs / "a" / "eval.json", "ppo", None, 0, [OK])
    other = tmp_path / "other"
    make(other)
    assert main(["report", "--runs", str(runs), "--out", str(tmp_path / "out"),
                 "--compare", str(other)]) == 2
    assert capsys.readouterr().err == f"davs report: error: {message.format(p=other)}\n"
    assert not (tmp_path / "out").exists()
