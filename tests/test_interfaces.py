"""What users expect of every command: ``--version`` names the tool, the package and the numba and
numpy it runs on, and exits 0; progress that stays readable in a log; the tested versions pinned."""

import importlib
import io
import json
import re
import sys
from pathlib import Path

import pytest

import firmware_ref
from host_tools.progress import progress_line

try:
    import tomllib
except ModuleNotFoundError:   # Python 3.10
    import tomli as tomllib

ENTRY_POINTS = ["firmware_ref.cli", "host_tools.cli", "firmware_ref.can.cli", "hil.cli", "host_tools.vectors_cli",
                "host_tools.campaign.cli", "hil.vcan_vm"]


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_every_command_has_a_version(module, capsys):
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"(pulsar-ssp-ref) {firmware_ref.__version__}" in out and "numba " in out and "numpy " in out


def test_progress_is_rewritten_on_a_terminal_and_one_line_an_update_elsewhere():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    log, tty = io.StringIO(), Terminal()
    for k in (1, 2):
        progress_line(f"{k}/2 chunks   ", log, final=k == 2)
        progress_line(f"{k}/2 chunks   ", tty, final=k == 2)
    assert log.getvalue() == "1/2 chunks\n2/2 chunks\n"
    assert tty.getvalue() == "\r1/2 chunks   \r2/2 chunks   \n"


def test_the_tested_versions_pin_every_dependency():
    """constraints.txt (what the README's commands install) names every dependency of the package
    and its test extra: a dependency added without it would install untested."""
    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]

    def norm(name):
        return re.sub(r"[-_.]+", "-", name).lower()

    pinned = {norm(line.split("==")[0]) for line in (root / "constraints.txt").read_text().splitlines()
              if line and not line.startswith("#")}
    needed = []
    for req in project["dependencies"] + project["optional-dependencies"]["test"]:
        marker = req.split(";")[1] if ";" in req else ""
        if "python_version < '3.11'" in marker and sys.version_info >= (3, 11):
            continue
        needed.append(norm(re.match(r"[A-Za-z0-9_.\-]+", req).group(0)))
    assert needed and not [n for n in needed if n not in pinned]


def test_verbosity_reaches_the_log_before_or_after_a_subcommand():
    import logging

    from firmware_ref.cli_args import parse_args
    from host_tools.cli import build_parser as emu_parser

    root = logging.getLogger()
    before = root.level
    try:
        parse_args(emu_parser(), ["-vv", "list"])
        assert root.level == logging.DEBUG
        parse_args(emu_parser(), ["list", "-v"])
        assert root.level == logging.INFO
        parse_args(emu_parser(), ["list", "-q"])
        assert root.level == logging.ERROR
        parse_args(emu_parser(), ["list"])
        assert root.level == logging.WARNING
    finally:
        root.setLevel(before)


def test_the_python_example_runs_and_its_fix_tightens(capsys):
    import runpy

    runpy.run_path(str(Path(__file__).resolve().parents[1] / "examples" / "solve_from_python.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "batch: CONVERGED" in out and "refused" not in out
    sigmas = [float(x) for x in re.findall(r"sigma_h +([0-9.]+) m$", out, re.M)]
    assert len(sigmas) >= 3 and sigmas[-1] < sigmas[0]


def test_ssp_solve_plots_the_fix_and_the_residuals(tmp_path, capsys):
    from firmware_ref import cli

    out = tmp_path / "fix.png"
    code = cli.main([str(Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"), "--plot", str(out)])
    assert code == 0     # the report is printed; the chi-square test passes (the ionosphere's scale estimated)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000
    assert f"wrote {out}" in capsys.readouterr().err


def test_ssp_solve_csv_is_one_header_and_one_fix(capsys):
    import csv

    from firmware_ref import cli

    log = str(Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv")
    assert cli.main([log, "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 1 and rows[0]["status"] == "converged" and abs(float(rows[0]["lat_deg"]) - 45.5) < 0.01
    assert cli.main([log, "--csv", "--json"]) == 2
    assert "choose one" in capsys.readouterr().err


def test_a_log_with_an_epoch_gives_a_gga_sentence(tmp_path, capsys):
    from dataclasses import replace as dc_replace

    from firmware_ref import cli
    from firmware_ref.measlog import LogError, read_log, write_log

    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    meas = dc_replace(read_log(example), epoch_utc="2026-12-15T06:00:00Z")
    log = tmp_path / "epoch.csv"
    write_log(log, meas)
    assert read_log(log).epoch_utc == "2026-12-15T06:00:00Z"
    assert cli.main([str(log), "--nmea", "--no-iono-estimate"]) == 1   # printed; the test fails: quality 0
    gga = capsys.readouterr().out.strip()
    body, check = gga[1:].split("*")
    x = 0
    for ch in body:
        x ^= ord(ch)
    f = body.split(",")
    assert gga.startswith("$GNGGA,") and int(check, 16) == x and f[6] == "0" and f[7] == "01"
    t_last = float(meas.t_rx_s[-1])
    assert f[1][:6] == f"06{int(t_last // 60):02d}{int(t_last % 60):02d}"
    assert abs(int(f[2][:2]) + float(f[2][2:]) / 60.0 - 45.5017) < 1e-3 and f[3] == "N" and f[5] == "W"
    assert cli.main([str(example), "--nmea"]) == 2 and "epoch_utc" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("# epoch_utc: yesterday\n" + example.read_text())
    with pytest.raises(LogError, match=r"bad.csv:1: epoch_utc 'yesterday' is not an ISO 8601 time"):
        read_log(bad)


def test_gga_at_the_calendar_s_end_is_a_one_line_error(tmp_path, capsys):
    """Before: an OverflowError traceback (epoch 9999-12-31T23:59:59Z plus the rows' times)."""
    from dataclasses import replace as dc_replace

    from firmware_ref import cli
    from firmware_ref.measlog import read_log, write_log

    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    log = tmp_path / "late.csv"
    write_log(log, dc_replace(read_log(example), epoch_utc="9999-12-31T23:59:59Z"))
    assert cli.main([str(log), "--nmea"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ssp-solve: error: no GGA sentence: epoch_utc 9999-12-31T23:59:59Z") and "\n" not in err


@pytest.mark.parametrize("lat,field", [(45.99999999, "4600.00000"), (45.5, "4530.00000"), (-0.0000001, "0000.00001")])
def test_gga_minutes_never_read_60(lat, field):
    """Before: 45.99999999 deg printed as 4559 + 60.00000 minutes ('455960.00000')."""
    from types import SimpleNamespace

    from firmware_ref.cli import gga_sentence

    body = gga_sentence(SimpleNamespace(lla=(lat, 10.0, 5.0)), "2026-12-15T06:00:00Z", 1.0, 1, True)
    assert body.split(",")[2] == field


def test_a_cold_cache_is_announced_once_not_a_silent_wait(tmp_path, monkeypatch, capsys):
    """Before: the first run compiled for ~2 minutes saying nothing."""
    import numba

    import firmware_ref
    from firmware_ref import cli

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    note = firmware_ref.compile_note()
    assert note.startswith("compiling the solver's kernels for this machine") and str(tmp_path) in note
    (tmp_path / "firmware_ref_x").mkdir()
    (tmp_path / "firmware_ref_x" / "solver.solve_cold-69.py311.nbi").write_bytes(b"")
    assert firmware_ref.compile_note() is None
    assert "for these workspace sizes" in firmware_ref.compile_note(non_default_sizes=True)
    # ssp-solve says it before the solve, once (checked without compiling a second workspace)
    asked = []
    monkeypatch.setattr(cli, "compile_note", lambda other_sizes: asked.append(other_sizes) or "compiling (test)")
    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    assert cli.main([str(example), "--json"]) == 0
    assert asked == [False] and capsys.readouterr().err.startswith("ssp-solve: compiling (test)\n")


def test_a_pass_that_cannot_determine_its_clock_is_named_and_pinnable(tmp_path, capsys):
    """Before: the report said 'a pass cannot determine its own clock' without naming it, and
    suggested short_pass = 1, which ssp-solve had no option for."""
    from dataclasses import replace as dc_replace

    from firmware_ref import cli
    from firmware_ref.measlog import read_log, write_log

    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    meas = read_log(example)
    pid = meas.pass_id.copy()
    pid[200] = 7
    log = tmp_path / "short.csv"
    write_log(log, dc_replace(meas, pass_id=pid))
    assert cli.main([str(log)]) == 1
    out = capsys.readouterr().out
    assert "pass        7: 2 observations over 0 s cannot determine its clock" in out and "--short-pass pin" in out
    assert cli.main([str(log), "--short-pass", "pin", "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out)["status"] == "converged"


def _parsers():
    from firmware_ref.can.cli import build_parser as node
    from firmware_ref.cli import build_parser as solve
    from hil.cli import build_parser as hil
    from host_tools.cli import build_parser as emu
    return {"ssp-solve": solve(), "ssp-node": node(), "ssp-emu": emu(), "ssp-hil": hil()}


def _all_actions(parser):
    import argparse
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_actions(sub)
        else:
            yield parser.prog, action


def test_every_option_of_every_tool_says_what_it_does():
    """Before: ssp-node's --solver and --no-tropo had no help."""
    bare = [f"{prog} {a.option_strings[0]}" for p in _parsers().values() for prog, a in _all_actions(p)
            if a.option_strings and not a.help]
    assert not bare, bare


@pytest.mark.parametrize("tool", ["ssp-solve", "ssp-node", "ssp-emu", "ssp-hil"])
def test_every_example_in_a_tool_s_help_parses(tool):
    """Before: ssp-emu --help's TLE example failed (no --seed)."""
    import shlex

    from firmware_ref.cli_args import parse_args
    parser = _parsers()[tool]
    examples = [line.split("#")[0].split("&")[0].split(">")[0].split("|")[0].strip()
                for line in (parser.epilog or "").splitlines()
                if line.strip().startswith(tool + " ")]
    assert examples, f"{tool} --help shows no example"
    for ex in examples:
        parse_args(parser, shlex.split(ex)[1:])   # argparse exits 2 on an example that does not parse


@pytest.mark.parametrize("module", ["firmware_ref.cli", "host_tools.cli", "firmware_ref.can.cli", "hil.cli",
                                    "host_tools.vectors_cli", "host_tools.campaign.cli"])
def test_a_crash_never_exits_with_a_verdict_s_code(module, monkeypatch, capsys):
    """Before: an unexpected exception left with Python's 1, which means 'fix unusable', 'budget
    exceeded' or 'mismatch'. The codes are stated once (docs/exit-codes.md)."""
    from firmware_ref import cli_args
    mod = importlib.import_module(module)

    def boom(*_args, **_kwargs):
        raise RuntimeError("injected")

    monkeypatch.setattr(mod, "parse_args", boom)
    assert mod.main(["--help-never-parsed"]) == cli_args.EXIT_INTERNAL == 3
    err = capsys.readouterr().err
    assert "internal error (a bug, not your input): RuntimeError: injected" in err and err.count("\n") == 1
    doc = (Path(__file__).resolve().parents[1] / "docs" / "exit-codes.md").read_text()
    for code in (cli_args.EXIT_OK, cli_args.EXIT_VERDICT, cli_args.EXIT_UNUSABLE, cli_args.EXIT_INTERNAL):
        assert f"| {code} |" in doc
