"""Issue 2, test 7: real receiver data nobody here made ($SSP_REAL_DATA_DIR), solved cold.

Pinned figures (seen when written): Pixel 7 Pro GPS L1, 5 epochs: 0.99 m horizontal (the phone's
own WLS: 4.8 m); Iridium Doppler only, 35 s: 118.4 m horizontal (a plain GN over position and
drift: 120-135 m). The margins allow small numerical changes, not a different answer.
"""

import json

import numpy as np
import pytest

from firmware_ref.api import SspSolver, enu_error
from firmware_ref.measlog import read_log
from firmware_ref.status import Status

CASES = {
    # file stem: (expected horizontal error [m], margin [m], solver settings)
    "gsdc2023-pixel7pro-gpsl1": (0.99, 1.0, {"use_tropo": 0}),
    "iridium-hongkong-doppler": (118.4, 10.0, {"use_tropo": 0}),
}


@pytest.mark.parametrize("stem", CASES)
def test_real_log_solves_without_prior(real_data_dir, stem):
    expected, margin, settings = CASES[stem]
    log = real_data_dir / f"{stem}.csv"
    truth = json.loads(log.with_name(f"{stem}.truth.json").read_text())
    s = SspSolver(**settings)
    s.load(read_log(log))
    sol = s.solve()
    assert sol.status == Status.CONVERGED
    e, n, u = enu_error(sol.ecef_m, truth["ecef_m"])
    horiz = float(np.hypot(e, n))
    print(f"{stem}: horizontal {horiz:.2f} m, up {u:.2f} m, sigma_h {sol.sigma_h_m:.2f} m")
    assert abs(horiz - expected) < margin, horiz
