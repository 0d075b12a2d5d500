"""The counter-based generator of the deployed modules; it lives in :mod:`torch_hri.prng` (the sensor models
of :mod:`torch_hri.sim.sensing` draw from it too) and is re-exported here."""

from ..prng import counter_normal, counter_uniform, hash32, stream_key

__all__ = ["hash32", "stream_key", "counter_uniform", "counter_normal"]
