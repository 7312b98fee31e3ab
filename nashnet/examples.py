"""Games used by the bundled scenarios that need code (``kind = "python"``)."""
import math


def nonquadratic(i, x):
    """Example 2 of the paper (Section V), dJ_i/dx_i at estimate x (i is 1-based):
    J1 = x1^2/2 + x1 (x2+x3+x4+x5)     J2 = e^(x2/2)/2 + x2 x4     J3 = x3^2/2 + x1^3
    J4 = ln(e^x4) + x4^2 + x3^3        J5 = x5^2 - 5 x5 + x1^3 x2 + x3 x4^4
    ln(e^x4) is x4, written so to avoid overflow."""
    x1, x2, x3, x4, x5 = x
    if i == 1:
        return x1 + x2 + x3 + x4 + x5
    if i == 2:
        return math.exp(min(x2 / 2, 700.0)) / 4 + x4
    if i == 3:
        return x3
    if i == 4:
        return 1 + 2 * x4
    if i == 5:
        return 2 * x5 - 5
    raise ValueError(f"player {i} is not in 1..5")
