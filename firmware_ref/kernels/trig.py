"""Sine, cosine and arcsine without branches or library calls, for the broadcast ionosphere model
inside the row loop's block (normal.model_block_iono): a loop that calls libm's sin is not vectorised
(no vector math library here, and none on a microcontroller), so each row paid ~80 ns for the
model's five calls (measured). These are polynomials and selects only, the same in the C port.

- sin_cos(x): Cody-Waite reduction by pi/2 (pi/2 in three parts of 33 bits each, so k * part is
  exact for |k| < 2^20), then the Taylor series on |r| <= pi/4, to r^15 for sin and r^16 for cos (the
  first terms left out are below 5e-17 and 2e-18), each summed as its even and odd halves. Valid
  for |x| <= TRIG_MAX_ARG: the model's arguments stay below 10 rad.
- asin(s): the Taylor series asin(a) = a sum c_n a^(2n), c_n = (2n)! / (4^n n!^2 (2n + 1)), on
  a = |s| <= 1/2, and asin(a) = pi/2 - 2 asin(sqrt((1 - a) / 2)) above (one series, its argument
  selected); 24 terms leave out less than 1e-17 at a^2 = 1/4, summed as their even and odd
  halves in a^4.

Measured against math.sin / cos / asin (tests/test_models.py): within 4e-16 absolute.
"""

import math
from fractions import Fraction

import numba

ONE_SIXTH = 1.0 / 6.0   # multiplications for divisions: without fast-math a compiler keeps x / 6.0 a division
TRIG_MAX_ARG = 1.0e4   # |x| for sin_cos: the reduction's k * (pi/2 part) stays exact far beyond it

# pi to 40 digits (a mathematical constant), for the reduction's parts: pi/2 = PIO2_1 + PIO2_2 + PIO2_3
_PI = Fraction("3.141592653589793238462643383279502884197")


def _split33(v: Fraction) -> float:
    """v rounded to a double with 33 significant bits (so that k times it is exact for |k| < 2^20)."""
    e = math.frexp(float(v))[1]
    q = Fraction(2) ** (33 - e)
    return float(Fraction(round(v * q)) / q)


PIO2_1 = _split33(_PI / 2)
PIO2_2 = _split33(_PI / 2 - Fraction(PIO2_1))
PIO2_3 = float(_PI / 2 - Fraction(PIO2_1) - Fraction(PIO2_2))
TWO_OVER_PI = float(2 / _PI)
PI_HALF = float(_PI / 2)

# Taylor coefficients, exact fractions rounded once: sin r = r + r z (S[0] + z (S[1] + ...)), z = r^2;
# cos r = 1 + z (C[0] + z (C[1] + ...)); asin a = a + a z (A[0] + z (A[1] + ...)), z = a^2
SIN_TAYLOR = tuple(float(Fraction((-1) ** n, math.factorial(2 * n + 1))) for n in range(1, 8))
COS_TAYLOR = tuple(float(Fraction((-1) ** n, math.factorial(2 * n))) for n in range(1, 9))
ASIN_TAYLOR = tuple(float(Fraction(math.factorial(2 * n), 4 ** n * math.factorial(n) ** 2 * (2 * n + 1)))
                    for n in range(1, 25))


# Each series summed as its even and odd terms, two Horner chains in z^2 (_series): half the chain
# of dependent multiply-adds of one sweep in z, which is what bounds the ionosphere's row loop (not
# its number of operations); and the arcsine's 24 terms as two loops of 12, which LLVM unrolls
# before it vectorises the row loop around them (it does so only up to ~12 terms, measured; one
# of 24 left the whole row loop scalar)
SIN_TAYLOR_EVEN, SIN_TAYLOR_ODD = SIN_TAYLOR[0::2], SIN_TAYLOR[1::2]
COS_TAYLOR_EVEN, COS_TAYLOR_ODD = COS_TAYLOR[0::2], COS_TAYLOR[1::2]
ASIN_TAYLOR_EVEN, ASIN_TAYLOR_ODD = ASIN_TAYLOR[0::2], ASIN_TAYLOR[1::2]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _horner_from(coefs, z, p):
    """Horner's scheme continued from p: coefs[0] + z (coefs[1] + ... + z (coefs[-1] + z p))."""
    for k in range(len(coefs) - 1, -1, -1):
        p = coefs[k] + z * p
    return p


@numba.njit(cache=True, error_model="numpy", inline="always")
def _series(even, odd, z, w):
    """even[0] + odd[0] z + even[1] z^2 + odd[1] z^3 + ... at w = z^2, as E(w) + z O(w): two
    chains of Horner's scheme, each half as long as one over all the terms."""
    return _horner_from(even[:-1], w, even[-1]) + z * _horner_from(odd[:-1], w, odd[-1])


@numba.njit(cache=True, error_model="numpy", inline="always")
def sin_cos(x):
    """(sin x, cos x) for |x| <= TRIG_MAX_ARG, within 4e-16 of libm's."""
    k = math.floor(x * TWO_OVER_PI + 0.5)
    r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3
    z = r * r
    w = z * z
    s = r + r * z * _series(SIN_TAYLOR_EVEN, SIN_TAYLOR_ODD, z, w)
    c = 1.0 + z * _series(COS_TAYLOR_EVEN, COS_TAYLOR_ODD, z, w)
    q = k - 4.0 * math.floor(k * 0.25)    # quadrant 0..3
    sin_x = s if q == 0.0 else (c if q == 1.0 else (-s if q == 2.0 else -c))
    cos_x = c if q == 0.0 else (-s if q == 1.0 else (-c if q == 2.0 else s))
    return sin_x, cos_x


@numba.njit(cache=True, error_model="numpy", inline="always")
def asin(s):
    """arcsin of s in [-1, 1] (clamped), within 4e-16 of libm's: one series, on a or on
    sqrt((1 - a) / 2), a = |s|."""
    a = min(abs(s), 1.0)
    small = a <= 0.5
    z = a * a if small else 0.5 * (1.0 - a)
    t = a if small else math.sqrt(z)
    p = t + t * z * _series(ASIN_TAYLOR_EVEN, ASIN_TAYLOR_ODD, z, z * z)
    v = p if small else PI_HALF - 2.0 * p
    return v if s >= 0.0 else -v
