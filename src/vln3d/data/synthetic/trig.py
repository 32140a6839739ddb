"""sin and cos from float64 ``+ - *`` only, so camera poses have the same bits on every CPU.

libm's and numpy's sin/cos are not bit-portable: glibc picks an FMA variant at load time and
numpy has SIMD versions per instruction set, and a last-bit difference in a pose moves every
ray of that camera. Here: reduction by pi/2 (Cody-Waite, two constants), then Taylor series on
|r| <= pi/4 to degree 23 (truncation below 1e-19), evaluated by Horner in a fixed order.
Accuracy is about 1 ulp, which is all a synthetic camera needs.
"""

from __future__ import annotations

PIO2_HI = 1.5707963267341256  # pi/2 split so that k * PIO2_HI is exact for |k| < 2^20
PIO2_LO = 6.077100506506192e-11
TWO_OVER_PI = 0.6366197723675814
DEG = 0.017453292519943295  # pi / 180

_SIN = [(-1.0) ** k / _f for k, _f in enumerate([1.0, 6.0, 120.0, 5040.0, 362880.0, 39916800.0,
                                                 6227020800.0, 1307674368000.0, 355687428096000.0,
                                                 1.21645100408832e17, 5.109094217170944e19,
                                                 2.585201673888498e22])]
_COS = [(-1.0) ** k / _f for k, _f in enumerate([1.0, 2.0, 24.0, 720.0, 40320.0, 3628800.0, 479001600.0,
                                                 87178291200.0, 20922789888000.0, 6.402373705728e15,
                                                 2.43290200817664e18, 1.1240007277776077e21])]


def _poly(coeffs: list[float], x2: float) -> float:
    acc = 0.0
    for c in reversed(coeffs):
        acc = acc * x2 + c
    return acc


def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) for |x| < 1e5 radians."""
    x = float(x)
    if not abs(x) < 1e5:
        raise ValueError(f"sincos: |x| must be below 1e5 rad, got {x}")
    k = round(x * TWO_OVER_PI)  # Python round: half to even, an int
    r = (x - k * PIO2_HI) - k * PIO2_LO
    r2 = r * r
    s, c = r * _poly(_SIN, r2), _poly(_COS, r2)
    return ((s, c), (c, -s), (-s, -c), (-c, s))[k % 4]


def sin(x: float) -> float:
    return sincos(x)[0]


def cos(x: float) -> float:
    return sincos(x)[1]
