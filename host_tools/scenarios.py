"""Named scenarios (``ssp-emu list``). Every one names its oscillator and environment."""

from __future__ import annotations

from dataclasses import replace

from .emulator import Errors, Scenario, ScenarioError

MONTREAL = (45.5017, -73.5673, 40.0)   # the paper's live-sky site

_IOV = dict(constellation="pulsar-iov", user_lla=MONTREAL, rate_hz=1.0, mask_deg=10.0,
            min_max_elevation_deg=55.0)
_FOC = dict(constellation="pulsar-foc", mask_deg=0.0, environment="outdoor", oscillator="ocxo")

SCENARIOS: dict[str, Scenario] = {}


def _add(sc: Scenario) -> None:
    SCENARIOS[sc.name] = sc


_add(Scenario("iov-outdoor", "Pulsar-0 (520 km, 97 deg), a 61 deg pass over Montreal, roof antenna, "
              "1 Hz, premium OCXO (the paper's live-sky setting)", environment="outdoor",
              oscillator="ocxo-good", **_IOV))
_add(Scenario("iov-outdoor-typical", "iov-outdoor on a typical day: the whole truth ionosphere (30 / 6 TECU, that "
              "day's weather from the seed) and the Klobuchar set broadcast for it, which the solver applies; "
              "the pass at 19:10 local time", environment="outdoor", oscillator="ocxo-good",
              errors=Errors(iono_level="typical"), **_IOV))
_add(Scenario("iov-outdoor-dual", "iov-outdoor-typical on X1 and X5 at every epoch: the solver combines each "
              "pair into one ionosphere-free row", environment="outdoor", oscillator="ocxo-good",
              errors=Errors(iono_level="typical"), **{**_IOV, "signal": "X1+X5"}))
_add(Scenario("iov-outdoor-ocxo", "iov-outdoor with a standard OCXO", environment="outdoor",
              oscillator="ocxo", **_IOV))
_add(Scenario("iov-outdoor-tcxo", "iov-outdoor with a typical TCXO: its wander moves a single-pass fix by "
              "kilometres", environment="outdoor", oscillator="tcxo", **_IOV))
_add(Scenario("iov-window", "the same pass behind a 3rd-floor window (12 dB), premium OCXO",
              environment="window", oscillator="ocxo-good", **_IOV))
_add(Scenario("iov-indoor", "the same pass in a 5th-floor stairwell (33 dB, fading, multipath): under a "
              "minute above the tracking threshold, premium OCXO", environment="indoor",
              oscillator="ocxo-good", **_IOV))
_add(Scenario("iov-outdoor-3pass", "three consecutive Pulsar-0 passes over Montreal, each with its own "
              "clock states, 0.5 Hz, TCXO", environment="outdoor", oscillator="tcxo", n_passes=3,
              **{**_IOV, "rate_hz": 0.5}))
for lat in (0, 30, 60):
    _add(Scenario(f"foc-lat{lat}", f"FOC constellation, user at {lat} deg N 0 deg E 0 m (paper 5.1), 0 deg "
                  "mask, the first complete pass, 1 Hz, OCXO", user_lla=(float(lat), 0.0, 0.0), rate_hz=1.0,
                  **_FOC))
    for n in (2, 3):
        _add(Scenario(f"foc-lat{lat}-{n}pass", f"foc-lat{lat} with the next {n - 1} pass(es) of the same "
                      "satellite, 0.5 Hz", user_lla=(float(lat), 0.0, 0.0), rate_hz=0.5, n_passes=n, **_FOC))


def scenario(name: str, errors: str = "default", **overrides) -> Scenario:
    """The named scenario, with error preset 'default' or 'none' and setting overrides."""
    if name not in SCENARIOS:
        raise ScenarioError(f"unknown scenario {name!r}; run 'ssp-emu list' (known: {', '.join(SCENARIOS)})")
    if errors not in ("default", "none"):
        raise ScenarioError(f"--errors must be 'default' or 'none', got {errors!r}")
    sc = SCENARIOS[name]
    if errors == "none":
        sc = replace(sc, errors=Errors.none())
    sc = replace(sc, **{k: v for k, v in overrides.items() if v is not None})
    sc.validate()
    return sc
