"""The one eager-mode memo behind the fast control step (and nothing else).

A control step at batch 1 is dominated by per-op dispatch, so recomputing tensors that only depend on
slowly changing state every step costs real time: the positive gains exp(log k), the RBF network's
quadratic form (~12 ops), the Panda's FK pass shared by G(q), Jᵀ(q)f and M(q) at the same q.
:func:`memo` keeps such a value next to its owner, keyed on the *identity, version counter, storage and
values* of the tensors it was built from, so in-place edits (an optimizer step, ``load_state_dict``,
``.to()``, ``with torch.no_grad(): p.copy_(...)``, and ``p.data.add_(...)``, which changes neither the
version nor the storage) rebuild it without anyone having to call a refresh. The value check is one
``torch.equal`` per key against a copy taken when the value was built.

The memo is an eager-mode device only. It steps aside, calling ``build()`` directly, whenever
keeping Python state would be wrong or invisible to the tool at hand:

- a gradient is wanted through a key (grad mode on and a key ``requires_grad``): the value must be
  part of the autograd graph;
- ``torch.jit.trace`` (a cached value would be baked into the trace as a constant),
  ``torch.compile`` / ``torch.export`` (``torch.compiler.is_compiling()``: the traced graph gets the
  plain tensor code and its own CSE), functorch transforms (``torch.func.jvp``/``vmap``/``grad``:
  the keys may be wrapped tensors), inference-mode keys (they have no version counter).

TorchScript cannot call it at all (it is Python state), so scriptable code guards the call::

    if torch.jit.is_scripting():
        M, b = self._quadratic_form()                 # plain tensor code, compiled
    else:
        M, b = memo(self, "quadratic_form", (self.log_scale, self.log_variance, self.offset),
                    self._quadratic_form)

``torch.jit.is_scripting()`` is resolved while compiling, so the ``else`` branch is never compiled and
the scripted forward is exactly ``build``'s tensor code.

Contract for ``build``: a pure function of the key tensors (and of constants that never change
after construction); it is called without arguments. The memo holds references to its keys, so an
identity match can never be a recycled address.
"""

from __future__ import annotations

from typing import Callable, Tuple, TypeVar

import torch

__all__ = ["memo", "memo_clear"]

T = TypeVar("T")

_SLOT = "_memo"
_get_tracing_state = torch._C._get_tracing_state
_functorch_active = torch._C._functorch.peek_interpreter_stack


def memo(owner: object, slot: str, keys: Tuple[torch.Tensor, ...], build: Callable[[], T],
         check_values: bool = True) -> T:
    """``build()``, reused while every tensor in ``keys`` is the same object with the same version
    counter, storage and values; see the module docstring for when it is bypassed.

    ``check_values=False`` skips the value comparison: for keys that are the call's own inputs (the
    robot models' FK pass keyed on the ``q`` a control step passes to G(q), Jᵀ(q)f and M(q)), not
    parameters someone may edit through ``.data``."""
    if _get_tracing_state() is not None or _functorch_active() is not None or torch.compiler.is_compiling():
        return build()
    # plain loops, not generators: this runs several times per control step and must stay far
    # below the cost of the few ops it saves (~1 µs for two keys)
    if torch.is_grad_enabled():
        for t in keys:
            if t.requires_grad:
                return build()
    try:
        stamp = []
        for t in keys:
            stamp.append(t._version)
            stamp.append(t.data_ptr())
    except RuntimeError:  # inference tensors carry no version counter
        return build()
    store = owner.__dict__.get(_SLOT)
    if store is None:
        store = owner.__dict__[_SLOT] = {}
    hit = store.get(slot)
    # module.to()/.double() swap a parameter's storage without bumping its version: hence data_ptr.
    # An edit through ``.data`` (``p.data.add_(1)``, ``p.data.clamp_()``) bumps neither the version nor
    # the storage: hence the values themselves, compared with the copies taken at build time.
    if hit is not None and hit[1] == stamp and len(hit[0]) == len(keys):
        for a, b, v in zip(hit[0], keys, hit[3]):
            if a is not b or (check_values and not torch.equal(v, b)):
                break
        else:
            return hit[2]
    val = build()
    store[slot] = (keys, stamp, val, [t.detach().clone() for t in keys] if check_values else [None] * len(keys))
    return val


def memo_clear(owner: object) -> None:
    """Drop every memoised value of ``owner`` (they are rebuilt on the next call)."""
    owner.__dict__.pop(_SLOT, None)
