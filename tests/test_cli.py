"""The geo6d command line: every sub-command is registered, and the demo's core section runs."""
import subprocess
import sys

import numpy as np

from geo6d.cli import build_parser, main


def test_all_subcommands_registered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) >= {"demo", "verify", "features", "train", "eval", "study"}


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: geo6d" in capsys.readouterr().out


def test_core_demo_section_passes(capsys):
    from geo6d.app.demo import run_core_demo

    assert run_core_demo(seed=0) is True
    out = capsys.readouterr().out
    assert "roi_center_nearest_depth" in out and "solve_pose" in out


def test_demo_lives_in_the_app_layer():
    # geo6d.demo, the old name, still gives the demo's names and imports neither verification nor torch
    code = ("import sys, geo6d.demo as d, geo6d.app.demo as a; assert d.run_core_demo is a.run_core_demo; "
            "assert d.register is a.register; print(sorted(m for m in sys.modules "
            "if m.split('.')[0] in ('verification', 'torch') or m.startswith('geo6d.nn')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    from geo6d.app.demo import _K
    from geo6d.camera import LINEMOD_K

    # the demo's 128 × 128 crop camera: LineMOD's focal lengths, centre (64, 64), to the bit
    assert np.array_equal(_K, [[572.4114, 0.0, 64.0], [0.0, 573.57043, 64.0], [0.0, 0.0, 1.0]])
    assert _K[0, 0] == LINEMOD_K[0, 0] and _K[1, 1] == LINEMOD_K[1, 1]


def test_console_entry_point_help():
    out = subprocess.run([sys.executable, "-m", "geo6d", "--help"], capture_output=True, text=True, check=True)
    assert "verify" in out.stdout and "study" in out.stdout


def test_each_flag_has_one_meaning_across_commands():
    """Issue 21: a flag means the same in every sub-command.  BOP split folders are --bop-split,
    YCB-V frames --ycbv-frames; --split is only eval's benchmark splits, --frame only the input frame."""
    from geo6d.cli import COMMANDS

    sub = next(a for a in build_parser(list(COMMANDS))._actions if a.dest == "command")
    seen: dict[str, set[str]] = {}
    for name, parser in sub.choices.items():
        for action in parser._actions:
            for opt in action.option_strings:
                seen.setdefault(opt, set()).add(name)
                text = (action.help or "").lower()
                if "bop split folder" in text:
                    assert opt == "--bop-split", (name, opt, action.help)
                if "ycb-v frame" in text or "ycb-video frame" in text:
                    assert opt == "--ycbv-frames", (name, opt, action.help)
    assert seen.get("--split", set()) <= {"eval"} and seen.get("--frame", set()) <= {"train", "study"}
    assert {"train", "eval", "features", "score", "show"} <= seen["--bop-split"] | {"eval"}
