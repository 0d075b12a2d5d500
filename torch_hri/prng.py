"""A counter-based random number generator in plain int64 tensor ops, so Python and C++ draw the same numbers.

``torch.Generator`` state does not travel inside a TorchScript or ``torch.export`` graph, and a
libtorch program seeded the same way would not reproduce Python's stream anyway. A deployed module
therefore draws from a *stateless* generator: the i-th number of stream ``s`` under seed ``k`` is a
hash of (k, s, i). The hash is the 32-bit "lowbias32" integer finaliser (public domain, by Chris
Wellons' hash-prospector search):

    x ^= x >> 16;  x *= 0x7feb352d;  x ^= x >> 15;  x *= 0x846ca68b;  x ^= x >> 16      (mod 2^32)

computed in int64 with the 32-bit products split into 16-bit halves (no signed overflow). Uniforms
are (h + ½) / 2^32 ∈ (0, 1); normals come from the Box-Muller transform of two such uniforms. Every
op is an integer op or one IEEE float op, so the same libtorch gives the same bits in both languages.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["hash32", "stream_key", "counter_uniform", "counter_normal"]

def _mul32(x: Tensor, c: int) -> Tensor:
    """x * c mod 2^32 for int64 x in [0, 2^32) and a 32-bit constant c, without leaving int64."""
    lo = c & 0xFFFF
    hi = c >> 16
    return (x * lo + (((x * hi) & 0xFFFF) << 16)) & 0xFFFFFFFF


def hash32(x: Tensor) -> Tensor:
    """The lowbias32 finaliser of the low 32 bits of an int64 tensor: int64 in [0, 2^32), same shape."""
    x = x & 0xFFFFFFFF
    x = x ^ (x >> 16)
    x = _mul32(x, 0x7FEB352D)
    x = x ^ (x >> 15)
    x = _mul32(x, 0x846CA68B)
    return x ^ (x >> 16)


def stream_key(seed: int, stream: int) -> int:
    """The 32-bit key of (seed, stream), computed once in Python: hash32(seed ^ hash32(stream))."""
    h = int(hash32(torch.tensor([stream & 0xFFFFFFFF], dtype=torch.int64))[0])
    return int(hash32(torch.tensor([(seed & 0xFFFFFFFF) ^ h], dtype=torch.int64))[0])


def counter_uniform(key: int, counter: Tensor) -> Tensor:
    """Uniform numbers in (0, 1), float64, one per entry of the non-negative int64 ``counter`` (same shape),
    for the stream ``key`` of :func:`stream_key`: (hash32(hash32(c_lo ^ key) ^ c_hi) + ½) / 2^32."""
    h = hash32(hash32((counter & 0xFFFFFFFF) ^ key) ^ (counter >> 32))
    return (h.to(torch.float64) + 0.5) * (1.0 / 4294967296.0)


def counter_normal(key: int, counter: Tensor) -> Tensor:
    """Standard normal numbers, float64, one per entry of the int64 ``counter`` (Box-Muller on the uniforms
    of counters 2c and 2c + 1)."""
    u = counter_uniform(key, torch.cat([counter * 2, counter * 2 + 1]))
    n = counter.shape[0]
    return torch.sqrt(-2.0 * torch.log(u[:n])) * torch.cos((2.0 * math.pi) * u[n:])
