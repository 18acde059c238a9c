"""Every subcommand reports bad input as one line ``error: …`` on stderr and exits 2 (no
traceback; ``--debug`` shows it); a core install (no extras) has a working ``geo6d`` that
names the extra a command needs; ``geo6d --help`` imports no command module, so neither a
missing extra nor a ``verification.py`` of the user's can break it."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import geo6d
from geo6d.cli import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
CUDA_MISSING = "expected 'device' cpu here"


def _one_error_line(capsys, argv: list[str], match: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert match in err, err
    return err


def _run(args, cwd=ROOT, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})


# ----------------------------------------------------------------------------- one line, exit 2
def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"geo6d {geo6d.__version__}"


def _no_checks(monkeypatch):
    """Make running the checks an error: what is refused must be refused before they run (a check
    of order, not of wall-clock time, which a busy machine stretches)."""
    import verification.pipeline

    def refuse(*args, **kwargs):
        raise AssertionError("the checks ran before the bad argument was refused")

    monkeypatch.setattr(verification.pipeline, "run_all", refuse)


def test_verify_missing_data_folder_fails_fast(capsys, tmp_path, monkeypatch):
    _no_checks(monkeypatch)
    _one_error_line(capsys, ["verify", "--data", str(tmp_path / "nonexistent")],
                    "expected --data as the shared data folder (with lmo/, ycbv_original/), got ")


def test_demo_negative_seed(capsys):
    _one_error_line(capsys, ["demo", "--seed", "-1"], "expected a non-negative --seed, got -1")
    assert "== geo6d demo" not in capsys.readouterr().out  # refused before anything ran


def test_score_and_show_missing_files(capsys, tmp_path):
    _one_error_line(capsys, ["score", str(tmp_path / "missing.csv"), "--bop-root", str(tmp_path / "nope")],
                    "expected a BOP dataset folder, got no such folder")
    _one_error_line(capsys, ["score", str(tmp_path / "missing.csv"), "--bop-root", str(tmp_path)],
                    "expected a BOP19 results CSV, got no such file")
    _one_error_line(capsys, ["show", "--bop-root", str(tmp_path / "nope"), "--scene", "1", "--image", "1"],
                    "expected a BOP dataset folder, got no such folder")


def test_directories_and_output_paths_are_named_before_any_work(capsys, tmp_path, monkeypatch):
    (tmp_path / "runs").mkdir()
    _one_error_line(capsys, ["score", str(tmp_path / "runs"), "--bop-root", str(tmp_path)],
                    "expected a BOP19 results CSV, got a directory")
    _no_checks(monkeypatch)
    _one_error_line(capsys, ["verify", "--json", str(tmp_path / "runs"), "--only", "identity"],
                    f"expected --json as a file to write, got '{tmp_path / 'runs'}', which is a directory")
    (tmp_path / "file").write_text("")
    _one_error_line(capsys, ["verify", "--json", str(tmp_path / "file" / "r.json"), "--only", "identity"],
                    "which is a file")
    csv = tmp_path / "r.csv"
    csv.write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    _one_error_line(capsys, ["score", str(csv), "--bop-root", str(tmp_path), "--out", str(tmp_path / "runs")],
                    "expected --out as a file to write")
    _one_error_line(capsys, ["show", "--bop-root", str(tmp_path), "--scene", "1", "--image", "1",
                             "--out", str(tmp_path / "runs")], "expected --out as a file to write")
    try:
        import torch  # noqa: F401 - eval needs it
    except ImportError:
        return
    _one_error_line(capsys, ["eval", str(tmp_path / "runs")], "expected a checkpoint file, got a directory")
    _one_error_line(capsys, ["eval", str(csv), "--out", str(tmp_path / "runs")], "expected --out as a file to write")


def test_eval_missing_and_foreign_checkpoint(capsys, tmp_path):
    pytest.importorskip("torch")
    _one_error_line(capsys, ["eval", str(tmp_path / "nonexistent.pt")], "expected a checkpoint file, got no such file")
    passwd = tmp_path / "passwd"  # /etc/passwd's kind of content, wherever the tests run
    passwd.write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\n")
    for path in (passwd, Path("/etc/passwd")):
        if path.is_file():
            err = _one_error_line(capsys, ["eval", str(path)],
                                  "expected a checkpoint written by geo6d train (torch.save)")
            assert len(err) < 300 and "weights_only" not in err, err  # torch's advice is not the user's problem
    # an OSError is "what: 'file'", not "[Errno 2] …"
    err = _one_error_line(capsys, ["eval", str(tmp_path / "nonexistent.pt")], "no such file")
    assert "Errno" not in err


def test_device_cuda_without_cuda(capsys, tmp_path):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    _one_error_line(capsys, ["train", "--device", "cuda", "--out", str(tmp_path / "r")], CUDA_MISSING)
    _one_error_line(capsys, ["eval", str(tmp_path / "any.pt"), "--device", "cuda"], CUDA_MISSING)
    _one_error_line(capsys, ["study", "--quick", "--device", "cuda", "--out", str(tmp_path / "s")], CUDA_MISSING)
    _one_error_line(capsys, ["train", "--device", "gpu", "--out", str(tmp_path / "r")],
                    "expected 'device' as cpu, cuda or cuda:N, got 'gpu'")
    assert not (tmp_path / "r").exists()


def test_train_bad_counts(capsys, tmp_path):
    pytest.importorskip("torch")
    out = str(tmp_path / "r")
    _one_error_line(capsys, ["train", "--epochs", "0", "--out", out], "expected a positive 'epochs', got 0")
    # it used to render, fit the normaliser on nothing and fail with "non-finite entries in 'R'"
    _one_error_line(capsys, ["train", "--n-train", "0", "--out", out],
                    "expected a positive data 'n_train' (--n-train) to train on, got 0")
    _one_error_line(capsys, ["train", "--row", "bogus", "--out", out], "expected --row from [")
    assert not (tmp_path / "r").exists()


def test_study_unknown_row(capsys, tmp_path):
    pytest.importorskip("torch")
    _one_error_line(capsys, ["study", "--quick", "--rows", "bogus", "--out", str(tmp_path / "s")],
                    "got unknown ['bogus']")


def test_real_process_prints_one_line_and_debug_the_traceback(tmp_path):
    for args in (["verify", "--data", str(tmp_path / "nonexistent")], ["demo", "--seed", "-1"]):
        r = _run(["-m", "geo6d", *args])
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: expected "), r.stderr
    r = _run(["-m", "geo6d", "--debug", "demo", "--seed", "-1"])
    assert r.returncode == 1 and "Traceback" in r.stderr and "ValueError: expected a non-negative" in r.stderr
    r = _run(["-m", "verification", "--data", str(tmp_path / "nonexistent")])
    assert r.returncode == 2 and r.stderr.startswith("error: expected --data") and "Traceback" not in r.stderr


def test_eval_foreign_file_in_a_real_process():
    pytest.importorskip("torch")
    if not Path("/etc/passwd").is_file():
        pytest.skip("no /etc/passwd")
    r = _run(["-m", "geo6d", "eval", "/etc/passwd"])
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("error: expected a checkpoint written by geo6d train"), r.stderr


# ----------------------------------------------------------------------------- lazy parser, core install
def test_every_command_has_its_module_and_help():
    full = build_parser(COMMANDS)  # every module registered
    sub = next(a for a in full._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert helps == {name: c.help for name, c in COMMANDS.items()}


_BLOCKER = """
import importlib.abc, sys
BLOCK = {"torch", "open3d", "matplotlib", "PIL", "sympy", "tqdm"}  # every optional dependency
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, _Block())
for m in list(sys.modules):
    if m.split(".")[0] in BLOCK:
        del sys.modules[m]
"""

_CORE = _BLOCKER + """
from geo6d.cli import main
argv = sys.argv[1:]
if argv[0] == "read_png":
    from geo6d.readers.images import read_png
    try:
        read_png("frame.png")
    except ModuleNotFoundError as exc:
        print(f"{exc.name}: {exc}")
    sys.exit(0)
try:
    rc = main(argv)
except SystemExit as exc:
    rc = exc.code
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("verification", "torch") or m.startswith("geo6d.nn")
                or m in ("geo6d.app.demo", "geo6d.app.data_cli", "geo6d.app.show", "geo6d.app.score_cli"))
print("loaded:", loaded)
sys.exit(rc)
"""


def test_core_install_help_and_extras(tmp_path):
    r = _run(["-c", _CORE, "--help"])
    assert r.returncode == 0, r.stderr
    assert all(name in r.stdout for name in COMMANDS) and "loaded: []" in r.stdout
    r = _run(["-c", _CORE, "train", "--help"])  # the parser of a torch command needs no torch (geo6d.nn is lazy)
    assert r.returncode == 0 and "--bop-root" in r.stdout and "'torch'" not in r.stdout.split("loaded:")[1], r.stderr
    r = _run(["-c", _CORE, "--version"])
    assert r.returncode == 0 and geo6d.__version__ in r.stdout
    for args, line in ((["train", "--epochs", "1", "--out", str(tmp_path / "r")],
                        "error: geo6d train needs torch, which is not installed: pip install 'geo6d[torch]'"),
                       (["eval", "x.pt"], "error: geo6d eval needs torch, which is not installed: "
                                          "pip install 'geo6d[torch]'"),
                       (["verify", "--only", "render"], "error: geo6d verify needs open3d, which is not installed: "
                                                        "pip install 'geo6d[verify]'"),
                       (["demo", "--no-study"], "error: geo6d demo needs open3d, which is not installed: "
                                                "pip install 'geo6d[all]'")):
        r = _run(["-c", _CORE, *args])
        assert r.returncode == 2 and r.stderr.strip() == line, (args, r.stderr)
        assert "== geo6d demo" not in r.stdout  # refused before its first line
    r = _run(["-c", _CORE, "read_png"])
    assert r.stdout.strip() == "PIL: reading dataset images (BopDataset, YcbvDataset) needs Pillow: " \
                               "pip install 'geo6d[data]'", r.stdout + r.stderr


def test_users_verification_module_does_not_break_help(tmp_path):
    (tmp_path / "verification.py").write_text("raise SystemExit('the user verification.py was imported')\n")
    r = _run(["-m", "geo6d", "--help"], cwd=tmp_path)
    assert r.returncode == 0 and "verify" in r.stdout, r.stderr
    harmless = tmp_path / "other"
    harmless.mkdir()
    (harmless / "verification.py").write_text("VALUE = 1\n")
    r = _run(["-m", "geo6d", "verify", "--only", "umeyama"], cwd=harmless)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("error: expected geo6d's 'verification' package") and "verification.py" in r.stderr


def test_missing_mask_folder_names_the_flag(capsys):
    lmo = Path("/work/shared/data/lmo")
    if not (lmo / "test" / "000002").is_dir():
        pytest.skip("real LM-O data (../shared/data/lmo) not present")
    assert main(["features", "--bop-root", str(lmo), "--scene", "2", "--image", "3", "--mask-dir", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--mask-dir" in err and "expected a mask folder 'nope'" in err, err
