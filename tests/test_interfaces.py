"""What users expect of every command: ``--version`` names the tool, the package and the numba and
numpy it runs on, and exits 0; progress that stays readable in a log; the tested versions pinned."""

import importlib
import io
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
