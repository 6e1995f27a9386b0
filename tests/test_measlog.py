"""Issue 2, test 6: bad logs give one-line errors naming file, line and column; the CLI contract."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scenarios import CLOCK_STEP_M, USER_ECEF, exact_rows, iov_orbit, one_clock_passes, stack

from firmware_ref.cli import main
from firmware_ref.measlog import COLUMNS, LogError, read_log, write_log

HEADER = ",".join(COLUMNS)


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "pass.csv"
    meas = stack(exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 2.0), bias_m=5.0,
                            drift_mps=-1.0))
    meas.cn0_dbhz[:] = 45.0
    write_log(path, meas, comments=["exact single pass, test fixture"])
    return path, meas


def lines_of(path):
    return path.read_text().splitlines()


def write(tmp_path, lines, name="bad.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_round_trip_is_exact(good_log):
    path, meas = good_log
    back = read_log(path)
    for name in ("t_rx_s", "sat_pos_m", "sat_vel_mps", "pr_m", "dopp_hz", "cn0_dbhz", "freq_hz"):
        assert np.array_equal(getattr(back, name), getattr(meas, name)), name
    assert back.row_labels[0] == f"{path}:3"        # comment line, header, then the first row


def test_clock_adjustment_column_round_trips_and_may_be_empty(tmp_path, good_log):
    """clk_adj_ms (the receiver's reported clock steps) is written and read back exactly; a log
    whose lines leave it empty reads as not reported (NaN); a value that is no number is an error
    naming its line and column."""
    from dataclasses import replace

    path, meas = good_log
    assert np.all(np.isnan(read_log(path).clk_adj_ms))     # written empty: not reported
    adj = replace(meas, clk_adj_ms=np.full(len(meas), -3.0))
    write_log(tmp_path / "adj.csv", adj)
    assert np.array_equal(read_log(tmp_path / "adj.csv").clk_adj_ms, adj.clk_adj_ms)
    lines = lines_of(tmp_path / "adj.csv")
    lines[4] = lines[4][: lines[4].rindex(",")] + ",three"
    with pytest.raises(LogError, match=r"bad.csv:5: column 'clk_adj_ms': cannot parse 'three'"):
        read_log(write(tmp_path, lines))


def test_column_order_free_unknown_columns_ignored_pass_from_gaps(tmp_path, good_log):
    path, _ = good_log
    rows = [line.split(",") for line in lines_of(path)[1:]]
    keep = [i for i, c in enumerate(rows[0]) if c != "pass"]
    order = list(reversed(keep))
    out = [",".join([rows[0][i] for i in order] + ["extra"])]
    out += [",".join([r[i] for i in order] + ["x"]) for r in rows[1:]]
    m = read_log(write(tmp_path, out))
    assert np.all(m.pass_id == 0) and len(m) == len(rows) - 1


@pytest.mark.parametrize("mutate, expect", [
    (lambda L: [L[0].replace("sat_vz_mps", "vz")] + L[1:], r"bad.csv:1: missing required column\(s\) sat_vz_mps"),
    (lambda L: L[:1], r"bad.csv:1: empty log: a header but no measurement rows"),
    (lambda L: [], r"bad.csv:1: empty log: no header row"),
    (lambda L: L[:2] + [L[2].replace(L[2].split(",")[9], "12x", 1)] + L[3:],
     r"bad.csv:3: column 'pr_m': cannot parse '12x' as a number"),
    (lambda L: L[:3] + [L[3].replace(L[3].split(",")[3], "nan", 1)] + L[4:],
     r"bad.csv:4: column 'sat_x_m': non-finite value 'nan'"),
    (lambda L: L[:2] + [L[3], L[2]] + L[4:], r"bad.csv:4: column 't_rx_s': time goes backwards \(102.0 after 104.0\)"),
    (lambda L: L[:2] + [L[2] + ",1"] + L[3:], r"bad.csv:3: 15 fields, the header has 14"),
    (lambda L: L[:2] + [",".join(f if k not in (9, 10) else "" for k, f in enumerate(L[2].split(",")))] + L[3:],
     r"bad.csv:3: columns 'pr_m' and 'dopp_hz' are both empty"),
    (lambda L: L[:2] + [",".join(f if k != 1 else "2.5" for k, f in enumerate(L[2].split(",")))] + L[3:],
     r"bad.csv:3: column 'sv': '2.5' is not an integer"),
])
def test_bad_logs_name_file_line_column(tmp_path, good_log, mutate, expect):
    lines = lines_of(good_log[0])[1:]        # drop the comment: line numbers start at the header
    bad = write(tmp_path, mutate(lines))
    with pytest.raises(LogError, match=expect):
        read_log(bad)
    # the CLI prints the same as one line on stderr and exits 2
    proc = subprocess.run([sys.executable, "-m", "firmware_ref.cli", str(bad)], capture_output=True,
                          text=True)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and "ssp-solve: error:" in proc.stderr


def test_missing_file_and_non_utf8(tmp_path):
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "nope.csv")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe" + HEADER.encode())
    with pytest.raises(LogError, match="not UTF-8"):
        read_log(p)


def test_cli_json_contract(good_log, capsys):
    path, _ = good_log
    assert main([str(path), "--json", "--no-tropo"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("status", "iterations", "ecef_m", "lla", "clock", "cov_ecef_m2", "sigma_h_m",
                "sigma_v_m", "n_used", "n_rejected", "rms_pr_m", "rms_rr_mps"):
        assert key in out, key
    assert out["status"] == "converged"
    assert np.linalg.norm(np.array(out["ecef_m"]) - USER_ECEF) < 0.01
    assert out["clock"][0]["bias_m"] == pytest.approx(5.0, abs=0.01)
    assert np.array(out["cov_ecef_m2"]).shape == (3, 3)


def test_cli_options_and_errors(good_log, capsys):
    path, _ = good_log
    assert main([str(path), "--solver", "gn", "--sigma-pr", "2", "--sigma-rr", "0.02", "--no-tropo",
                 "--init", "45.5,-73.6,0"]) == 0
    assert "status      converged" in capsys.readouterr().out
    for bad, msg in [(["--init", "45,-73"], "--init wants LAT,LON,H"),
                     (["--init", "95,0,0"], "latitude must be in"),
                     (["--sigma-pr", "-1"], "'sigma_pr_m' = -1.0 is outside"),
                     (["--clock-prior"], "--clock-prior needs --oscillator CLASS or --clock-q")]:
        assert main([str(path), *bad]) == 2
        assert msg in capsys.readouterr().err
    assert main(["--footprint"]) == 0
    assert "total (aligned)" in capsys.readouterr().out


def test_cli_clock_prior_reads_the_log_s_clock_adjustments(tmp_path, capsys):
    """ssp-solve --clock-prior on a three-pass log whose receiver stepped its clock by 10 ms a pass
    and said so (clk_adj_ms): the links hold exactly (chi-square ~0, two degrees of freedom a link
    more than without the prior); the same log with one step more on the last pass than reported
    fails the chi-square test."""
    meas = stack(*one_clock_passes(report_steps=True)[0])
    meas.cn0_dbhz[:] = 45.0
    write_log(tmp_path / "three.csv", meas)
    args = ["--json", "--no-tropo", "--clock-q", "3.6e-3,7.1e-5"]
    assert main([str(tmp_path / "three.csv"), *args]) == 0
    off = json.loads(capsys.readouterr().out)
    assert main([str(tmp_path / "three.csv"), *args, "--clock-prior"]) == 0
    on = json.loads(capsys.readouterr().out)
    assert on["dof"] == off["dof"] + 4 and on["chi2"] < 1e-6
    assert np.linalg.norm(np.array(on["ecef_m"]) - USER_ECEF) < 0.01
    meas.pr_m[meas.pass_id == 2] += CLOCK_STEP_M
    write_log(tmp_path / "stepped.csv", meas)
    main([str(tmp_path / "stepped.csv"), *args, "--clock-prior"])
    assert json.loads(capsys.readouterr().out)["integrity"]["chi2_test_passed"] is False


@pytest.mark.parametrize("key,first,second", [
    ("epoch_utc", "2026-12-15T06:00:00Z", "2026-12-15T07:00:00Z"),
    ("iono_klobuchar", "9.3e-09 0 -5.96e-08 0 88064 0 -393216 65536 0",
     "1.1e-08 0 -5.96e-08 0 88064 0 -393216 65536 0"),
])
def test_two_conflicting_header_lines_are_refused(tmp_path, key, first, second):
    """Before: the last of two '# epoch_utc:' (or '# iono_klobuchar:') lines silently won. The same
    value twice is no conflict."""
    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    body = example.read_text()
    log = tmp_path / "two.csv"
    log.write_text(f"# {key}: {first}\n# {key}: {second}\n" + body)
    with pytest.raises(LogError, match=rf"two.csv:2: a second '# {key}:' line that differs from line 1's"):
        read_log(log)
    log.write_text(f"# {key}: {first}\n# {key}: {first}\n" + body)
    assert len(read_log(log)) > 0


def test_a_leap_second_epoch_is_read_and_gives_the_next_second(tmp_path, capsys):
    """Before: '23:59:60Z' was refused as 'not ISO 8601'."""
    from firmware_ref import cli
    from firmware_ref.measlog import epoch_datetime

    assert epoch_datetime("2016-12-31T23:59:60Z").isoformat() == "2017-01-01T00:00:00+00:00"
    assert epoch_datetime("2016-12-31T23:59:60.5Z").isoformat() == "2017-01-01T00:00:00.500000+00:00"
    example = Path(__file__).resolve().parents[1] / "examples" / "iov-outdoor.csv"
    log = tmp_path / "leap.csv"
    log.write_text("# epoch_utc: 2016-12-31T23:59:60Z\n" + example.read_text())
    assert read_log(log).epoch_utc == "2016-12-31T23:59:60Z"
    assert cli.main([str(log), "--nmea"]) == 0
    assert capsys.readouterr().out.startswith("$GNGGA,0009")   # 550 s after midnight
