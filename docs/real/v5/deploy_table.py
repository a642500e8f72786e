"""Print the deploy table of docs/real/v5/README.md from the JSONs beside this script.

    python docs/real/v5/deploy_table.py

Each row reads one ``davs deploy --backend sim`` or ``davs evaluate`` summary (scenes
0-19) written by the commands in the README; a file not written yet is skipped. The
columns are those of results/v3's deploy table, plus where the DAVS came from when none
was perceived (``davs_held_steps`` / ``davs_prior_steps``), and the fine-tuning curve
(success and mean length per 20 episodes of the fine-tuning run's ``monitor.csv``), and
the paired differences in length, scene by scene (the deploys and evaluations are
deterministic, so each scene's two episodes differ only by the checkpoint or the SOI).
"""

from __future__ import annotations

import json
from pathlib import Path

from davs.experiments.evaluate import mean_ci
from davs.experiments.monitor_csv import read_monitor

HERE = Path(__file__).resolve().parent
ROWS = [
    ("source, `davs evaluate` (sim env)", "before_evaluate_seeds0-19.json"),
    ("source, deploy, overhead SOI", "before_deploy_overhead.json"),
    ("source, deploy, perceiver's own SOI", "before_deploy_perceiver.json"),
    ("fine-tuned, `davs evaluate` (sim env)", "after_evaluate_seeds0-19.json"),
    ("fine-tuned, deploy, overhead SOI", "after_deploy_overhead.json"),
    ("fine-tuned, deploy, perceiver's own SOI", "after_deploy_perceiver.json"),
]
HEADER = ("run | success (perceived) | true success | mean length | first true success "
          "(mean step) | SOI points | SOI error mean / max (units) | rim covered | DAVS "
          "centroid / direction error | DAVS fallback / held / prior steps | safety events "
          "| wall")


def _row(label: str, data: dict) -> str:
    s, eps = data["summary"], data["episodes"]
    n = s["episodes"]
    cells = [label, f"{s['successes']}/{n}"]
    if "gt_success_rate" not in s:  # davs evaluate: the sim env's own test, privileged SOI
        fallback = s.get("davs_fallback_steps", 0)
        cells += [f"{s['successes']}/{n}", f"{s['mean_length']:.2f}", "—",
                  "36 (the whole rim)", "0", "—", "—", f"{fallback} / — / —", "—", "—"]
        return "| " + " | ".join(cells) + " |"
    firsts = [e["gt_first_success_step"] for e in eps if e["gt_first_success_step"] is not None]
    first = (f"{sum(firsts) / len(firsts):.2f} ({len(firsts)}/{n} reach it)" if firsts
             else "never")
    points = sum(e["soi_points_mean"] for e in eps) / n
    cells += [
        f"{round(s['gt_success_rate'] * n)}/{n}",
        f"{s['mean_length']:.2f}",
        first,
        f"{points:.1f}",
        f"{s['soi_error_mean']:.4f} / {s['soi_error_max']:.4f}",
        f"{100 * s['soi_coverage_mean']:.1f} %",
        f"{s['davs_centroid_error_deg']:.1f}° / {s['davs_direction_error_deg']:.1f}°",
        f"{s['davs_fallback_steps']} / {s['davs_held_steps']} / {s['davs_prior_steps']}",
        str(s["safety_events"]),
        f"{data['meta']['wall_seconds']:.0f} s",
    ]
    return "| " + " | ".join(cells) + " |"


def _curve(monitor: Path, per: int = 20) -> list[str]:
    """Success and mean length per ``per`` episodes of a run's monitor.csv, in the order
    the episodes ended (a last, partial block is left out), and over all of them."""
    rows = read_monitor(monitor)
    out = ["| episodes | success | mean length |", "| --- | --- | --- |"]
    for i in range(0, len(rows) - len(rows) % per, per):
        chunk = rows[i:i + per]
        ok = sum(r["success"] for r in chunk)
        length = sum(r["length"] for r in chunk) / per
        out.append(f"| {i + 1}–{i + per} | {ok}/{per} | {length:.2f} |")
    n = len(rows)
    out.append(f"| all {n} | {sum(r['success'] for r in rows)}/{n} | "
               f"{sum(r['length'] for r in rows) / n:.2f} |")
    return out


PAIRS = [
    ("fine-tuning, deploy with the overhead SOI", "before_deploy_overhead.json",
     "after_deploy_overhead.json"),
    ("fine-tuning, deploy with the perceiver's own SOI", "before_deploy_perceiver.json",
     "after_deploy_perceiver.json"),
    ("fine-tuning, `davs evaluate`", "before_evaluate_seeds0-19.json",
     "after_evaluate_seeds0-19.json"),
    ("source: overhead deploy against `davs evaluate`", "before_evaluate_seeds0-19.json",
     "before_deploy_overhead.json"),
    ("source: perceiver deploy against `davs evaluate`", "before_evaluate_seeds0-19.json",
     "before_deploy_perceiver.json"),
]


def _lengths(path: Path) -> dict[int, int]:
    return {e["seed"]: e["length"] for e in json.loads(path.read_text())["episodes"]}


def _pair(label: str, a: Path, b: Path) -> str:
    la, lb = _lengths(a), _lengths(b)
    d = [lb[k] - la[k] for k in sorted(la)]
    m, lo, hi = mean_ci(d)
    return (f"| {label} | {m:+.2f} [{lo:+.2f}, {hi:+.2f}] | "
            f"{sum(x < 0 for x in d)} / {sum(x == 0 for x in d)} / {sum(x > 0 for x in d)} |")


def main() -> None:
    print("| " + HEADER + " |")
    print("| " + " | ".join(["---"] * len(HEADER.split(" | "))) + " |")
    for label, name in ROWS:
        path = HERE / name
        if path.exists():
            print(_row(label, json.loads(path.read_text())))
    monitor = HERE / "finetune_overhead" / "monitor.csv"
    if monitor.exists():
        print()
        print("\n".join(_curve(monitor)))
    pairs = [(lab, HERE / a, HERE / b) for lab, a, b in PAIRS
             if (HERE / a).exists() and (HERE / b).exists()]
    if pairs:
        print()
        print("| change in length (second minus first, same scenes) | mean [95 % t interval] "
              "| scenes shorter / same / longer |")
        print("| --- | --- | --- |")
        for lab, a, b in pairs:
            print(_pair(lab, a, b))


if __name__ == "__main__":
    main()
