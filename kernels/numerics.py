"""Numerical constants every kernel shares."""

# The floor of a divisor that may be zero (a norm, an area, a sum of weights): far below any
# physical value, so it changes no real quotient, and a plain float, so it keeps float32
# arrays float32.
TINY = 1e-300
