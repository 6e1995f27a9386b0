"""Hostile files and command lines (issue 13, items 13-18): coordinates as users type them, exit
codes a CI can use, every defect of a file named by file, line and column (never a traceback), a
huge log refused at its first row too many, a vector check that compares every declared field,
and a campaign cache that trusts nothing it did not write."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scenarios import USER_ECEF, exact_rows, iov_orbit

from firmware_ref.cli import main as solve_main
from firmware_ref.cli_args import join_negative_lists
from firmware_ref.measlog import LogError, read_log, write_log
from hil.budgets import BudgetError, load_budgets
from host_tools.campaign.definitions import CAMPAIGNS
from host_tools.campaign.engine import run_chunks
from host_tools.vectors import build_set, check_results, from_f64, reference_results, write_set

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "iov-outdoor.csv"
HEADER = "t_rx_s,sv,pass,sat_x_m,sat_y_m,sat_z_m,sat_vx_mps,sat_vy_mps,sat_vz_mps,pr_m,dopp_hz,cn0_dbhz,freq_hz"


def run(*args, stdin=None, timeout=300):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, input=stdin)


@pytest.fixture(scope="module")
def exact_log(tmp_path_factory):
    """An exact pass (no errors at all): it converges and passes its chi-square test."""
    from firmware_ref.api import Measurements

    path = tmp_path_factory.mktemp("exact") / "exact.csv"
    write_log(path, Measurements.from_columns(**exact_rows(iov_orbit(), USER_ECEF, np.arange(100.0, 540.0, 2.0),
                                                           bias_m=5.0, drift_mps=0.3)))
    return path


def example_lines():
    return EXAMPLE.read_text().splitlines()


def write(tmp_path, lines, name="bad.csv"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p


# -- item 13: coordinates with a leading minus sign --------------------------------------------


def test_negative_lists_are_joined_to_their_option():
    assert join_negative_lists(["LOG", "--init", "-33.9,18.4,10", "--height-aid", "-20,5", "--json"]) == \
        ["LOG", "--init=-33.9,18.4,10", "--height-aid=-20,5", "--json"]
    assert join_negative_lists(["--lat", "-33.9"]) == ["--lat", "-33.9"]        # argparse's own case
    assert join_negative_lists(["-v", "-1,2"]) == ["-v", "-1,2"]                  # short flags left alone


def test_ssp_solve_takes_southern_and_western_coordinates(exact_log, capsys):
    """On the commit before the fix: 'argument --init: expected one argument'."""
    code = solve_main([str(exact_log), "--no-tropo", "--init", "-33.9,18.4,10", "--height-aid", "-20,5000"])
    captured = capsys.readouterr()
    assert code in (0, 1) and "expected one argument" not in captured.err
    assert "height aid  -20 m +- 5000 m (used)" in captured.out


# -- item 14: exit codes -------------------------------------------------------------------------


def test_ssp_solve_exit_codes(exact_log, tmp_path, capsys):
    assert solve_main([str(exact_log), "--no-tropo"]) == 0                   # converged, test passed
    assert solve_main([str(EXAMPLE)]) == 0                                   # the ionosphere's scale estimated
    assert solve_main([str(EXAMPLE), "--no-iono-estimate"]) == 1            # converged, test FAILED
    assert "chi2 test FAILED" in capsys.readouterr().out
    lines = example_lines()
    f = lines[200].split(",")
    f[2] = "7"
    lines[200] = ",".join(f)
    assert solve_main([str(write(tmp_path, lines))]) == 1                    # no estimate
    assert "pass_undetermined" in capsys.readouterr().out
    assert solve_main([str(tmp_path / "none.csv")]) == 2                     # unusable input
    for cmd in (["-m", "firmware_ref.cli", "--help"], ["-m", "host_tools.cli", "stream", "--help"]):
        assert "exit status" in run(*cmd).stdout


def test_stream_wait_exits_1_when_nothing_answers():
    p = run("-m", "host_tools.cli", "stream", "iov-outdoor", "--speed", "0", "--channel", "nobody-here",
            "--wait", "1")
    assert p.returncode == 1 and "no solution within 1 s" in p.stderr


# -- item 15: every defect names the file, line and column ---------------------------------------


def test_a_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + EXAMPLE.read_bytes())
    assert len(read_log(p)) == len(read_log(EXAMPLE))


@pytest.mark.parametrize("mutate, expect", [
    (lambda ls: ls[:5] + ['97.5,1,0,1,"2\n3",4,5,6,7,8,9,10,11'] + ls[5:], r"bad.csv:6: column 5: malformed CSV"),
    (lambda ls: ls[:6] + [ls[6].replace(",1,0,", ",1e30,0,", 1)] + ls[7:], r"bad.csv:7: column 'sv': '1e30' outside"),
    (lambda ls: ls[:6] + [ls[6].replace(",1,0,", ",1,1e30,", 1)] + ls[7:], r"bad.csv:7: column 'pass': '1e30' out"),
    (lambda ls: ls[:6] + [",".join(["1e308"] + ls[6].split(",")[1:])] + ls[7:],
     r"bad.csv:7: column 't_rx_s': '1e308' is beyond any plausible value"),
    (lambda ls: ls[:6] + [",".join(ls[6].split(",")[:9] + ["1e308"] + ls[6].split(",")[10:])] + ls[7:],
     r"bad.csv:7: column 'pr_m': '1e308' is beyond"),
])
def test_bad_values_name_file_line_and_column(tmp_path, mutate, expect):
    p = write(tmp_path, mutate(example_lines()))
    with pytest.raises(LogError, match=expect):
        read_log(p)
    r = run("-m", "firmware_ref.cli", p)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.splitlines()) == 1


def test_a_directory_or_binary_file_is_one_line_not_a_traceback(tmp_path):
    (tmp_path / "d.csv").mkdir()
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\xff\xfe\x00[iov-outdoor]\n")
    for args, msg in ((["-m", "firmware_ref.cli", tmp_path / "d.csv"], "is a directory"),
                      (["-m", "hil.cli", "run", "--scenario", "iov-outdoor", "--budgets", tmp_path], "is a directory"),
                      (["-m", "hil.cli", "run", "--scenario", "iov-outdoor", "--budgets", binary], "not UTF-8")):
        r = run(*args)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr
    with pytest.raises(BudgetError, match="is a directory"):
        load_budgets(tmp_path, "iov-outdoor")


@pytest.mark.parametrize("reader", ["head -1", "true"])
def test_a_closed_pipe_ends_quietly(reader):
    """A reader that stops early (head) or never reads (true): no BrokenPipeError traceback, which
    the commit before the fix printed under '| true'."""
    p = subprocess.run(f"{sys.executable} -m firmware_ref.cli {EXAMPLE} | {reader}", shell=True,
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.stderr == "" and (reader == "true" or p.stdout.startswith("ssp-solve:"))


# -- item 16: a log beyond N_MAX is refused at the row that goes beyond ---------------------------


def test_a_log_beyond_n_max_is_refused_at_its_first_row_too_many(tmp_path):
    lines = example_lines()
    garbage = ["this line is never read"] * 3
    p = write(tmp_path, lines[:4 + 100] + garbage)            # 100 rows, then junk
    with pytest.raises(LogError, match=r"bad.csv:105: more than 100 measurement rows.*N_MAX"):
        read_log(p, max_rows=100)
    with pytest.raises(LogError, match="bad.csv:105: 1 fields"):
        read_log(p)
    # passes: the one that is too many is named too
    lines2 = lines[:4] + [ln.replace(",1,0,", f",1,{k // 50},", 1) for k, ln in enumerate(lines[4:])]
    with pytest.raises(LogError, match=r"bad.csv:255: column 'pass': pass 5 is pass number 6, more than the "
                                       r"solver's 5 \(K_MAX \+ 1\)"):
        read_log(write(tmp_path, lines2), max_passes=5)
    rows = [ln.split(",", 1)[1] for ln in lines[4:]] * 5          # 2270 rows, time tags made increasing
    big = write(tmp_path, lines[:4] + [f"{1000.0 + 0.5 * k},{rest}" for k, rest in enumerate(rows)], "big.csv")
    r = run("-m", "firmware_ref.cli", big)
    assert r.returncode == 2 and "big.csv:" in r.stderr and "N_MAX" in r.stderr


# -- item 17: the vector check compares every declared field --------------------------------------


@pytest.fixture(scope="module")
def small_vectors():
    v = build_set(small=True)
    return v, reference_results(v)


@pytest.mark.parametrize("path, bump", [
    (("trace", 1, "accepted"), "flip"), (("trace", 0, "cost"), 1e-6), (("trace", 1, "chi2"), 1e-6),
    (("trace", 1, "normal_upper", 4), 1e-6), (("trace", 2, "rhs", 0), 1e-3), (("trace", 1, "dx", 2), 1e-4),
    (("trace", 1, "step_norm"), 1e-4), (("trace", 2, "mu"), 1e-6), (("trace", 0, "rms_pr_m"), 1e-6),
    (("trace", 0, "rms_rr_mps"), 1e-6), (("trace", 1, "x", 0), 1e-4),
])
def test_every_traced_field_is_compared(small_vectors, path, bump):
    """On the commit before the fix a port with wrong intermediates passed (4 of 11 tolerances)."""
    vec, ref = small_vectors
    assert check_results(vec, ref) == []
    bad = copy.deepcopy(ref)
    node = bad["cases"]["lm-iov-mid"]
    for key in path[:-1]:
        node = node[key]
    last = path[-1]
    if bump == "flip":
        node[last] = not node[last]
    else:
        node[last] = from_f64(node[last]) * (1 + bump) + bump
    msgs = check_results(vec, bad)
    field = path[2]
    assert len(msgs) == 1 and msgs[0].startswith(f"lm-iov-mid: trace[{path[1]}].{field}"), msgs


def test_refused_row_and_expected_status_are_compared(small_vectors):
    vec, ref = small_vectors
    bad = copy.deepcopy(ref)
    bad["cases"]["fail-time-order"]["refused_row"] += 1
    assert check_results(vec, bad) == ["fail-time-order: refused_row: 6, expected 5"]


@pytest.mark.parametrize("mutate, msg", [
    (lambda r: [r], "expected an object with a \"cases\" object, got a list"),
    (lambda r: {"cases": None}, "expected an object with a \"cases\" object"),
    (lambda r: {"cases": {**r["cases"], "lm-iov-mid": "ok"}}, "lm-iov-mid: expected an object, got a string"),
    (lambda r: _set(r, ("lm-iov-mid", "state", 1), None), "lm-iov-mid: state[1]: expected a number, got null"),
    (lambda r: _set(r, ("lm-iov-mid", "trace", 0, "cost"), "1.0"), "trace[0].cost: expected a number, got a string"),
    (lambda r: _set(r, ("lm-iov-mid", "trace", 0, "rhs"), [1.0]), "trace[0].rhs: 1 values, expected 6"),
    (lambda r: _set(r, ("lm-iov-mid", "trace"), None), "trace: expected a list of 4 iterations, got null"),
])
def test_malformed_results_are_named_not_a_traceback(tmp_path, small_vectors, mutate, msg):
    vec, ref = small_vectors
    bad = mutate(copy.deepcopy(ref))
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("]", r"\]")):
        check_results(vec, bad)
    write_set(vec, tmp_path / "v")
    (tmp_path / "r.json").write_text(json.dumps(bad))
    p = run("-m", "host_tools.vectors_cli", "check", tmp_path / "v", tmp_path / "r.json")
    assert p.returncode == 2 and "Traceback" not in p.stderr and "results file" in p.stderr


def _set(results, path, value):
    node = results["cases"]
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return results


def _check_cli(tmp_path, vec, results_text):
    write_set(vec, tmp_path / "v")
    (tmp_path / "r.json").write_text(results_text)
    return run("-m", "host_tools.vectors_cli", "check", tmp_path / "v", tmp_path / "r.json")


@pytest.mark.parametrize("mutate, msg", [
    (lambda v: {k: x for k, x in v.items() if k != "groups"}, "vector file: no 'groups'"),
    (lambda v: {**v, "groups": []}, "vector file: no groups: a set without cases checks nothing"),
    (lambda v: {**v, "groups": v["groups"][1:]}, "an incomplete or edited set"),
    (lambda v: {**v, "tolerances": {**v["tolerances"], "state": {"abs": "1e-6"}}},
     "vector file: tolerance state.abs: expected a number at least 0, got '1e-6'"),
    (lambda v: {**v, "groups": [{**v["groups"][0], "cases": [{k: x for k, x in v["groups"][0]["cases"][0].items()
                                                              if k != "expected"}]}, *v["groups"][1:]]},
     "lacks expected"),
])
def test_an_incomplete_or_malformed_vector_set_checks_nothing(tmp_path, small_vectors, mutate, msg):
    """Before: a vector file without groups gave 'all 0 cases match' and exit 0, one without
    'groups' or a case's 'expected' a KeyError, a tolerance given as a string a TypeError."""
    vec, ref = small_vectors
    bad = mutate(copy.deepcopy(vec))
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        check_results(bad, ref)
    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "vectors.json").write_text(json.dumps(bad))
    (tmp_path / "r.json").write_text(json.dumps(ref))
    p = run("-m", "host_tools.vectors_cli", "check", tmp_path / "v", tmp_path / "r.json")
    assert p.returncode == 2 and msg in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_results_with_extra_cases_or_from_another_set_do_not_pass(tmp_path, small_vectors):
    vec, ref = small_vectors
    extra = copy.deepcopy(ref)
    extra["cases"]["made-up"] = extra["cases"]["lm-iov-mid"]
    assert check_results(vec, extra) == ["made-up: in the results but not in the vector set"]
    other = {**copy.deepcopy(ref), "vectors_digest": "0" * 64}
    with pytest.raises(ValueError, match="made from the vector set 0000000000000000..., not this one"):
        check_results(vec, other)


def test_a_results_path_that_is_a_directory_or_a_number_beyond_a_double_is_one_line(tmp_path, small_vectors):
    """Before: IsADirectoryError and OverflowError tracebacks."""
    vec, ref = small_vectors
    write_set(vec, tmp_path / "v")
    p = run("-m", "host_tools.vectors_cli", "check", tmp_path / "v", tmp_path)
    assert p.returncode == 2 and "is a directory, not a results file" in p.stderr and "Traceback" not in p.stderr
    bad = copy.deepcopy(ref)
    bad["cases"]["lm-iov-mid"]["state"][0] = 10 ** 400
    text = json.dumps(bad)
    p = _check_cli(tmp_path, vec, text)
    assert p.returncode == 2 and "state[0]: 100000000000... (401 digits) is beyond a double" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


# -- item 18: the campaign cache trusts only what it wrote ----------------------------------------


def test_an_edited_cache_file_is_recomputed_and_said_so(tmp_path, monkeypatch):
    c = CAMPAIGNS["table3"]
    opts = {k: v for k, (v, _h) in c.options.items()}
    opts.update(seed=1, satellites=1, days=0.3, lats=[0.0], chunk_satellites=1)
    chunks = c.chunks(opts)
    first, st1 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st1["computed"] == len(chunks) and st1["stale"] == 0 and first
    path = sorted(tmp_path.glob("*.json"))[0]
    data = json.loads(path.read_text())
    data["records"][0]["h_m"] = 0.001                              # a hand edit
    path.write_text(json.dumps(data))
    again, st2 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st2["stale"] == 1 and st2["computed"] == 1 and again == first
    # a file written by other code (another version of the sources) is recomputed too
    data = json.loads(path.read_text())
    data["code_version"] = "0123456789abcdef"
    path.write_text(json.dumps(data))
    lines = []
    from host_tools.campaign import engine

    monkeypatch.setattr(engine, "print", lambda *a, **k: lines.append(" ".join(map(str, a))), raising=False)
    again, st3 = run_chunks("t", chunks, tmp_path, "serial", progress=False)
    assert st3["stale"] == 1 and again == first
    assert any("computed by other code" in ln and "recomputing" in ln for ln in lines)


# -- the plot and the truth sidecar: one-line errors with exit 2, before any solve ------------------


@pytest.mark.parametrize("target,msg", [("missing/fix.png", "no such directory"),
                                        ("fix.bmpx", "unknown format '.bmpx'"),
                                        ("EXAMPLE/fix.png", "no such directory")])
def test_a_bad_plot_path_is_one_line_before_the_solve(tmp_path, capsys, target, msg):
    """Before: a FileNotFoundError or ValueError traceback from matplotlib after the report."""
    target = str(EXAMPLE) + "/fix.png" if target.startswith("EXAMPLE") else str(tmp_path / target)
    assert solve_main([str(EXAMPLE), "--plot", target]) == 2
    out = capsys.readouterr()
    assert out.out == "" and out.err.startswith("ssp-solve: error: --plot") and msg in out.err
    assert out.err.count("\n") == 1


def test_a_plot_without_suffix_is_a_png_and_says_its_name(tmp_path, capsys):
    assert solve_main([str(EXAMPLE), "--plot", str(tmp_path / "fix")]) == 0
    assert (tmp_path / "fix.png").stat().st_size > 1000
    assert f"wrote {tmp_path / 'fix.png'}" in capsys.readouterr().err


@pytest.mark.parametrize("text,msg", [("{not json", "is not JSON"), ('{"lla": [1, 2, 3]}', "has no 'ecef_m'"),
                                      ('{"ecef_m": "here"}', "three finite numbers"),
                                      ('{"ecef_m": [1, 2]}', "three finite numbers"),
                                      ('[1, 2, 3]', "has no 'ecef_m'"),
                                      ('{"ecef_m": [1, 2, NaN]}', "three finite numbers")])
def test_a_malformed_truth_sidecar_is_named_by_every_tool(tmp_path, capsys, text, msg):
    """Before: ssp-solve ignored a file that was not JSON and died in TypeError or KeyError on one
    that was; ssp-hil --log and ssp-emu plot raised JSONDecodeError, KeyError or TypeError."""
    from hil.cli import main as hil_main
    from host_tools.cli import main as emu_main
    log = tmp_path / "iov-outdoor.csv"     # the budget file's table for it is [iov-outdoor]
    log.write_text(EXAMPLE.read_text())
    (tmp_path / "iov-outdoor.truth.json").write_text(text)
    for main in (lambda: solve_main([str(log)]),
                 lambda: hil_main(["run", "--log", str(log), "--budgets", str(ROOT / "hil" / "budgets.toml")]),
                 lambda: emu_main(["plot", str(log), "--out", str(tmp_path / "p.png")])):
        assert main() == 2
        err = capsys.readouterr().err.strip()
        assert "iov-outdoor.truth.json" in err and msg in err and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("args", [["--n-max", "1000000000"], ["--k-max", "100000"]])
def test_a_workspace_beyond_any_record_is_named(capsys, args):
    """Before: numpy's 'invalid shape in fixed-type tuple'."""
    assert solve_main([str(EXAMPLE), *args]) == 2
    err = capsys.readouterr().err
    assert "workspace sizes must be n_max <= 1,048,576 and k_max <= 64" in err and err.count("\n") == 1
