"""A small counter-based generator (SplitMix64) that lives in a uint64[1] array.

Every planner owns its own stream, so results depend only on the seed and not on what
else runs in the process, compiled or not.
"""

import math

import numba
import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53


def new_rng(seed: int) -> np.ndarray:
    """A generator state for ``seed`` (any Python int; reduced modulo 2**64)."""
    return np.array([seed % (1 << 64)], dtype=np.uint64)


@numba.njit(cache=True, nogil=True)
def next_u64(rng):
    rng[0] += _GOLDEN
    z = rng[0]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@numba.njit(cache=True, nogil=True)
def uniform(rng):
    """A float in [0, 1)."""
    return float(next_u64(rng) >> _S11) * _TO_UNIT


@numba.njit(cache=True, nogil=True)
def uniforms(rng, n):
    """``n`` floats in [0, 1), in stream order (for a stochastic model's own draws)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = uniform(rng)
    return out


@numba.njit(cache=True, nogil=True)
def randint(rng, n):
    """An integer in [0, n)."""
    return min(int(uniform(rng) * n), n - 1)


@numba.njit(cache=True, nogil=True)
def normal(rng):
    """A standard normal draw (Box-Muller from two uniforms)."""
    u = 1.0 - uniform(rng)  # in (0, 1]
    return math.sqrt(-2.0 * math.log(u)) * math.cos(2.0 * math.pi * uniform(rng))


@numba.njit(cache=True, nogil=True)
def normals(rng, n):
    """``n`` standard normal draws, in stream order (for a stochastic model's own draws)."""
    out = np.empty(n)
    for i in range(n):
        out[i] = normal(rng)
    return out
