"""CLI command: ``davs calibrate-handeye`` (the perceiver's ``T_flange_camera``).

Exit codes: 0 written, 2 bad input (too few poses, unreadable config, unwritable output, the
board found in too few frames, no robot at a configured address; one line on stderr),
1 the calibration was rejected (residual above the limits; nothing written) or the rig
stopped for safety (both arms stopped), 4 the calibrated config could not be written (a
full disk; the old file is left whole).
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib

from davs.cli.args import WRITE_FAILED, add_verbose, fail, int_at_least, out_file, setup_logging
from davs.files import write_text_atomic


def _calibrate(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    from pathlib import Path

    import numpy as np

    from davs.real.config import EXAMPLE_CONFIG, ConfigError, load_config, parse_config
    from davs.real.handeye import (
        HandEyeError,
        HandEyeSettings,
        format_config,
        record_of,
        run_calibration,
    )
    from davs.real.interfaces import DeviceUnavailable
    from davs.real.safety import SafetyStop

    settings = HandEyeSettings(corner_noise_px=args.pixel_noise_px)
    if args.poses < settings.min_poses:
        return fail(args, f"--poses must be at least {settings.min_poses}, got {args.poses}")
    if not (math.isfinite(args.pixel_noise_px) and args.pixel_noise_px >= 0):
        return fail(args, f"--pixel-noise-px must be a finite number >= 0, got "
                          f"{args.pixel_noise_px}")
    if args.pixel_noise_px > 0 and args.backend != "sim":
        return fail(args, "--pixel-noise-px is for the sim backend only")
    src = Path(args.config) if args.config else EXAMPLE_CONFIG
    try:
        cfg = load_config(src)
        text = src.read_text()
        format_config(text, None, None, str(src))  # can T_flange_camera be replaced?
    except (ConfigError, HandEyeError) as exc:
        return fail(args, str(exc))
    except (OSError, UnicodeDecodeError) as exc:
        return fail(args, f"cannot read the config {src}: {exc}")
    out = Path(args.out)
    try:
        # Before the first move: on hardware the arm flies every pose before the write.
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail(args, f"cannot create the folder of {out}: {exc.strerror or exc}")
    try:
        run = run_calibration(cfg, args.backend, args.poses, settings,
                              rng=np.random.default_rng(args.seed))
    except (HandEyeError, DeviceUnavailable) as exc:
        return fail(args, str(exc))
    except SafetyStop as exc:
        return fail(args, f"halted: {exc}", 1)
    res = run.result
    print(f"{res.poses_used} of {res.poses_planned} poses with the board (median distance "
          f"{res.board_distance_m:.3f} m); AX = XB residual, RMS over all pose pairs:")
    print(f"  {'method':<11} {'rot deg':>8} {'trans mm':>9} {'score mm':>9}")
    for m in res.methods:
        mark = "  <- best" if m is res.best else ""
        if not math.isfinite(m.score_mm):
            print(f"  {m.method:<11} {'failed (no solution)':>28}")
            continue
        print(f"  {m.method:<11} {m.rotation_rms_deg:8.4f} {m.translation_rms_mm:9.3f} "
              f"{m.score_mm:9.3f}{mark}")
    if not res.accepted:
        return fail(args, f"calibration rejected: the best residual "
                          f"({res.best.rotation_rms_deg:.3f} deg, "
                          f"{res.best.translation_rms_mm:.2f} mm) exceeds "
                          f"{settings.max_rotation_deg:g} deg / {settings.max_translation_mm:g} "
                          f"mm; {args.out} not written", 1)
    new = format_config(text, res.best.T_flange_camera,
                        record_of(res, run.backend, run.active_tcp, run.pose_source), str(src))
    check = parse_config(tomllib.loads(new), args.out)  # what we write must load back
    if not np.allclose(check.perceiver.tcp_offset.matrix(), res.best.T_flange_camera,
                       atol=1e-5):
        return fail(args, "internal error: the written T_flange_camera does not read back", 1)
    try:  # a file already at --out is replaced whole or not at all
        write_text_atomic(out, new)
    except OSError as exc:  # after the calibration: not bad input but an output lost
        return fail(args, f"cannot write {args.out}: {exc.strerror or exc}", WRITE_FAILED)
    print(f"wrote {args.out} (T_flange_camera from {res.best.method})")
    line = {"method": res.best.method, "poses_used": res.poses_used,
            "residual_rotation_deg": res.best.rotation_rms_deg,
            "residual_translation_mm": res.best.translation_rms_mm}
    err = run.errors()
    if err is not None:
        line.update(err)
    print(json.dumps(line))
    return 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    from davs.real.config import BACKENDS, EXAMPLE_CONFIG

    c = sub.add_parser("calibrate-handeye",
                       help="hand-eye calibration of the perceiver's camera (T_flange_camera) "
                            "from a ChArUco board")
    c.add_argument("--config", default=None, metavar="FILE.toml",
                   help=f"rig config (default: the shipped {EXAMPLE_CONFIG.name})")
    c.add_argument("--poses", type=int, required=True,
                   help="perceiver poses to visit (at least 3; the sim numbers use 60)")
    c.add_argument("--out", type=out_file, required=True, metavar="FILE.toml",
                   help="the config with T_flange_camera replaced and a [handeye] table")
    c.add_argument("--backend", choices=BACKENDS, default="sim")
    c.add_argument("--pixel-noise-px", type=float, default=0.0,
                   help="sim only: Gaussian noise (px) added to the detected corners")
    c.add_argument("--seed", type=int_at_least(0), default=0, help="the noise's seed")
    add_verbose(c)
    c.set_defaults(func=_calibrate)
