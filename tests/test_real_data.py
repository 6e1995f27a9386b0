"""Issue 2, test 7: real receiver data nobody here made, solved cold. The Pixel 7 Pro log ships in
tests/data/real (MIT, provenance there); the Iridium log is GPL-3.0 and not in the repository: its
cases read it from $SSP_REAL_DATA_DIR and skip, saying so, where that is unset.

Pinned figures (seen when written): Pixel 7 Pro GPS L1, 5 epochs: 0.99 m horizontal (the phone's
own WLS: 4.8 m); Iridium Doppler only: 120.8 m horizontal (a plain GN over position and drift:
120-135 m). The margins allow small numerical changes, not a different answer.

The Iridium log's time tags are minutes written as seconds: between two rows 1.86e-5 "s" apart its
satellite moves 8.3 m along its velocity of 7.45 km/s (1.1 ms), and over each satellite's rows the
states move ~60 times their own speed. A solver that keeps one ephemeris per pass (and evaluates it
at the time tags) cannot place such states on an orbit: the log as given is refused, naming the
satellite and the factor; with its tags read as minutes it is consistent (a fit error of 1.2 m, its
states being coarse) and solves.
"""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from firmware_ref.api import InputError, SspSolver, enu_error
from firmware_ref.measlog import read_log
from firmware_ref.status import Status

SHIPPED = Path(__file__).parent / "data" / "real"
CASES = {
    # file stem: (expected horizontal error [m], margin [m], solver settings, seconds per time tag unit)
    # its pseudoranges are corrected for both atmospheres already: neither model, no ionosphere scale
    "gsdc2023-pixel7pro-gpsl1": (0.99, 0.3, {"use_tropo": 0, "iono_estimate": 0}, 1.0),
    "iridium-hongkong-doppler": (120.8, 10.0, {"use_tropo": 0}, 60.0),
}


def _log(stem: str, request) -> Path:
    """The shipped log, else the one in $SSP_REAL_DATA_DIR (the real_data_dir fixture skips without it)."""
    shipped = SHIPPED / f"{stem}.csv"
    return shipped if shipped.exists() else request.getfixturevalue("real_data_dir") / f"{stem}.csv"


def test_a_log_whose_time_tags_are_not_seconds_is_refused_by_name(real_data_dir):
    s = SspSolver(use_tropo=0)
    with pytest.raises(InputError, match=r"sv \d+: its satellite states move (59|60)\.\d times as fast as their own "
                                         r"velocities .* are t_rx_s in seconds\?"):
        s.load(read_log(real_data_dir / "iridium-hongkong-doppler.csv"))
    assert s.ws.n_meas == 0


@pytest.mark.parametrize("stem", CASES)
def test_real_log_solves_without_prior(request, stem):
    expected, margin, settings, unit_s = CASES[stem]
    log = _log(stem, request)
    truth = json.loads(log.with_name(f"{stem}.truth.json").read_text())
    s = SspSolver(**settings)
    meas = read_log(log)
    s.load(replace(meas, t_rx_s=meas.t_rx_s * unit_s))
    sol = s.solve()
    assert sol.status == Status.CONVERGED
    e, n, u = enu_error(sol.ecef_m, truth["ecef_m"])
    horiz = float(np.hypot(e, n))
    print(f"{stem}: horizontal {horiz:.2f} m, up {u:.2f} m, sigma_h {sol.sigma_h_m:.2f} m")
    assert abs(horiz - expected) < margin, horiz


def test_a_corrected_log_solved_with_an_ionosphere_scale_fails_on_the_scale():
    """The Pixel log's pseudoranges carry no ionosphere: a scale estimated anyway runs to -10.5 (no
    ionosphere advances code) and moved the fix 32.8 m up; the test says so now, where before it
    only failed on its residuals, and the fix is not reported as good."""
    log = SHIPPED / "gsdc2023-pixel7pro-gpsl1.csv"
    s = SspSolver(use_tropo=0)
    s.load(read_log(log))
    sol = s.solve()
    assert sol.clocks[0].iono_scale < -5.0 and sol.iono_scale_plausible is False and not sol.chi2_test_passed
