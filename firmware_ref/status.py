"""Integer status codes returned by every kernel, and their messages (only here, at the edge).

Convention (libswiftnav, CMSIS): >= 0 means the state holds an estimate, < 0 means it does not.
Solver outcomes and input errors are separate ranges so a caller can tell "bad data" from
"hard geometry".
"""

import enum

# Solver outcomes: an estimate exists.
CONVERGED = 0
ITERATION_CAP = 1       # estimate = last accepted iterate; steps had not fallen below tolerance
AMBIGUOUS = 2           # converged, but a distinct fit (the mirror across the ground track) is about as good
DAMPING_LIMIT = 3       # estimate = last accepted iterate; LM's damping passed lm_mu_max (no step helps)
# Solver outcomes: no estimate.
SINGULAR = -1           # normal matrix not positive definite: geometry leaves the state unobservable
DIVERGED = -2           # iterate left the plausible region or became non-finite
TOO_FEW_MEASUREMENTS = -3  # fewer scalar observations than unknowns
# Input errors (from the buffer and settings checks), never from the iteration itself.
BUFFER_FULL = -10       # a push beyond N_MAX rows
PASS_OUT_OF_RANGE = -11  # pass index >= P_MAX (K > K_MAX) or negative
INVALID_INPUT = -12     # non-finite or impossible measurement field
INVALID_SETTINGS = -13  # a setting outside its documented range
TIME_NOT_MONOTONIC = -14  # a time tag earlier than the previous row
PASS_UNDETERMINED = -15  # a pass's rows cannot determine its own clock (too few, too short a span)
DUPLICATE_ROW = -16     # the satellite, carrier and time tag of a row already in the buffer
NO_EPHEMERIS = -17      # no ephemeris segment of the row's satellite covers its time tag
EPHEMERIS_OVERLAP = -18  # a segment overlapping one of the same satellite already in the table
EPHEMERIS_FULL = -19    # a segment beyond the table's MAX_SEGMENTS
CARRIER_TABLE_FULL = -20  # a row on a carrier beyond the table's MAX_CARRIERS distinct frequencies
EPHEMERIS_IN_USE = -21  # eph_reset while rows refer to the segments (buffer_reset empties both)


class Status(enum.IntEnum):
    """Python-side view of the kernel status codes."""

    CONVERGED = CONVERGED
    ITERATION_CAP = ITERATION_CAP
    AMBIGUOUS = AMBIGUOUS
    DAMPING_LIMIT = DAMPING_LIMIT
    SINGULAR = SINGULAR
    DIVERGED = DIVERGED
    TOO_FEW_MEASUREMENTS = TOO_FEW_MEASUREMENTS
    BUFFER_FULL = BUFFER_FULL
    PASS_OUT_OF_RANGE = PASS_OUT_OF_RANGE
    INVALID_INPUT = INVALID_INPUT
    INVALID_SETTINGS = INVALID_SETTINGS
    TIME_NOT_MONOTONIC = TIME_NOT_MONOTONIC
    PASS_UNDETERMINED = PASS_UNDETERMINED
    DUPLICATE_ROW = DUPLICATE_ROW
    NO_EPHEMERIS = NO_EPHEMERIS
    EPHEMERIS_OVERLAP = EPHEMERIS_OVERLAP
    EPHEMERIS_FULL = EPHEMERIS_FULL
    CARRIER_TABLE_FULL = CARRIER_TABLE_FULL
    EPHEMERIS_IN_USE = EPHEMERIS_IN_USE

    @property
    def has_estimate(self) -> bool:
        return self.value >= 0

    @property
    def message(self) -> str:
        return MESSAGES[self]


MESSAGES = {
    Status.CONVERGED: "converged: step below tolerance",
    Status.ITERATION_CAP: "iteration cap reached before the step fell below tolerance",
    Status.AMBIGUOUS: "ambiguous: another fit (mirror across the ground track) is almost as good; both reported",
    Status.DAMPING_LIMIT: "LM damping reached its ceiling (lm_mu_max): no step reduced the cost; last accepted "
                          "iterate kept",
    Status.SINGULAR: "normal matrix singular: the state is not observable from these measurements",
    Status.DIVERGED: "diverged: the iterate left the plausible region (radius, or a height outside "
                     "[height_min_m, height_max_m]) or became non-finite",
    Status.TOO_FEW_MEASUREMENTS: "too few measurements for the number of unknowns",
    Status.BUFFER_FULL: "measurement buffer full (N_MAX rows)",
    Status.PASS_OUT_OF_RANGE: "pass index out of range (more than K_MAX extra passes)",
    Status.INVALID_INPUT: "invalid measurement: non-finite or impossible value",
    Status.INVALID_SETTINGS: "invalid solver settings",
    Status.TIME_NOT_MONOTONIC: "time tag earlier than the previous measurement",
    Status.DUPLICATE_ROW: "a measurement of the same satellite on the same carrier at the same time tag is already "
                          "in the buffer",
    Status.NO_EPHEMERIS: "no ephemeris segment of the row's satellite covers its time tag (send the segment "
                         "before the measurements)",
    Status.EPHEMERIS_OVERLAP: "an ephemeris segment overlaps one of the same satellite already held",
    Status.EPHEMERIS_FULL: "ephemeris table full (MAX_SEGMENTS segments)",
    Status.CARRIER_TABLE_FULL: "carrier table full: the buffer holds rows on at most MAX_CARRIERS distinct carrier "
                               "frequencies",
    Status.EPHEMERIS_IN_USE: "the ephemeris table cannot be emptied while rows refer to it (reset the buffer, "
                             "which empties both)",
    Status.PASS_UNDETERMINED: "a pass cannot determine its own clock: fewer than its clock unknowns + 3 "
                              "observations, or one satellite over less than pass_min_span_s (drop it, "
                              "merge it, or pin its drift: setting short_pass = 1, ssp-solve --short-pass pin)",
}
