"""Checkpoints of the demo: the learned interaction law and the network weights, saved and reloaded safely."""

from __future__ import annotations

from pathlib import Path

import torch

from ..config import from_dict, to_dict
from ..io import atomic_torch_save, check_loaded_tensor, load_module_state, safe_torch_load
from ..robots.panda import Panda
from .builders import build_admittance, build_inner
from .config import HRIDemoConfig

__all__ = ["save_checkpoint", "load_checkpoint", "nominal_model_of", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "torch_hri.hri_demo/1"


def save_checkpoint(path, loop) -> None:
    """Atomically save the learned interaction law (P̄, L per axis) and the NN weights Ŵ of a
    :class:`~torch_hri.hri.double_loop.DoubleLoop` that has run its learn phase."""
    if loop.learned is None:
        raise RuntimeError("save_checkpoint: nothing learned yet (run the collect and learn phases first)")
    res = loop.learned.result
    # probe: fixed inputs and what the live modules answer, so a reload can be checked output for output
    g = torch.Generator().manual_seed(1234)
    N = loop.admittance.N
    u_hist = torch.randn(2, 3, N - 1, generator=g, dtype=torch.float64)
    y_hist = 0.01 * torch.randn(2, 3, 3 * N, generator=g, dtype=torch.float64)
    n = loop.panda.n_dof
    sig = {k: loop.panda.q_home.to(torch.float64) + 0.2 * torch.randn(2, n, generator=g, dtype=torch.float64)
           if k == "q" else 0.3 * torch.randn(2, n, generator=g, dtype=torch.float64)
           for k in loop.compensator.signal_names}
    with torch.no_grad():
        probe = {"u_hist": u_hist, "y_hist": y_hist, "u": loop.admittance.law(u_hist, y_hist),
                 "signals": sig, "nn_out": loop.compensator(sig)[0]}
    atomic_torch_save({
        "probe": probe,
        "format": CHECKPOINT_FORMAT,
        "config": to_dict(loop.cfg),
        "admittance": loop.admittance.state_dict(),
        "compensator": loop.compensator.state_dict(),
        "Pbar": res.Pbar.detach().clone(),
        "L": res.L.detach().clone(),
        "gamma": loop.learned.gamma,
        "K_learned": loop.learned.metrics.K_rec.detach().clone(),
        "K_model": loop.learned.dare.K.detach().clone(),
        # identification.enabled: the nominal model the law was learned through (mass (n,), com (n, 3), inertia
        # (n, 3, 3)), so an export runs the same model without repeating the excitation
        **({"nominal_model": loop.identification.tensors()}
           if getattr(loop, "identification", None) is not None and loop.identification.used else {}),
    }, path)


def load_checkpoint(path, panda: Panda | None = None):
    """Rebuild (config, OPFBAdmittance, RBFCompensator) from a checkpoint of :func:`save_checkpoint`.

    The file is loaded without unpickling objects (``safe_torch_load``), and every tensor is checked
    against the module that receives it before anything is copied (``torch_hri.io.load_module_state``:
    shape, floating dtype, finite). Raises FileNotFoundError for a missing file and ValueError (one
    line, naming the file and the entry) for a file of another format, a config this version cannot
    read, or tensors that do not fit the modules the config builds (shape, dtype, NaN/inf).
    """
    p = Path(path)
    src = f"checkpoint '{p}'"
    ck = safe_torch_load(p, "checkpoint", CHECKPOINT_FORMAT)
    missing = [k for k in ("config", "admittance", "compensator", "L") if k not in ck]
    if missing:
        raise ValueError(f"{src}: missing entries {missing}")
    try:
        cfg = from_dict(HRIDemoConfig, ck["config"])
        adm = build_admittance(cfg)
        _, _, comp, _ = build_inner(cfg, panda if panda is not None else Panda(build_chain=False))
    except (ValueError, TypeError, RuntimeError, KeyError) as e:
        raise ValueError(f"{src}: does not fit its own config ({str(e).splitlines()[0][:160]})") from None
    # L replaces the law's buffers, so it is checked against them, then the state dicts entry by entry
    check_loaded_tensor(ck["L"], adm.L.detach(), source=src, entry="L")
    adm.set_law(ck["L"].to(adm.L.dtype))
    load_module_state(adm, ck["admittance"], source=src, entry="admittance")
    load_module_state(comp, ck["compensator"], source=src, entry="compensator", batched={"W": 3})
    for key in ("Pbar", "K_learned", "K_model"):  # reported as they are: refuse NaN/inf or a non-float
        if key in ck:
            check_loaded_tensor(ck[key], None, source=src, entry=key, floating=True)
    nm = ck.get("nominal_model")
    if nm is not None:
        if not isinstance(nm, dict) or set(nm) != {"mass", "com", "inertia"}:
            raise ValueError(f"{src}: entry 'nominal_model' must hold exactly mass, com and inertia")
        n = None
        for key, tail in (("mass", ()), ("com", (3,)), ("inertia", (3, 3))):
            check_loaded_tensor(nm[key], None, source=src, entry=f"nominal_model.{key}", shape=(n,) + tail,
                                floating=True)
            n = int(nm[key].shape[0])
        if not bool((nm["mass"] > 0).all()):
            raise ValueError(f"{src}: entry 'nominal_model.mass' must be > 0 for every link")
        if not cfg.identification.enabled:
            raise ValueError(f"{src}: entry 'nominal_model' holds an identified model, but its config has "
                             f"identification.enabled = false")
        nominal_model_of(ck, panda if panda is not None else Panda(build_chain=False), source=src)
    return cfg, adm, comp, ck


def nominal_model_of(ck: dict, panda, source: str = "checkpoint"):
    """``panda`` with the identified link constants of a loaded checkpoint (its ``nominal_model`` entry, whose
    shapes and values :func:`load_checkpoint` checked), or ``panda`` itself when the checkpoint has none.

    Raises ValueError (one line naming ``source``) for links that do not fit ``panda`` or do not make a usable
    model: another number of links, a COM inertia that is not positive definite, a COM farther than 2 m from its
    joint, or a mass matrix at home that is not positive definite (an untrusted file could hold any of these)."""
    nm = ck.get("nominal_model")
    if nm is None:
        return panda
    from ..robots.identification import with_inertials

    where = f"{source}: entry 'nominal_model'"
    n = int(nm["mass"].shape[0])
    if n != panda.n_dof:
        raise ValueError(f"{where} has {n} links, the robot {panda.n_dof}")
    I = nm["inertia"].to(torch.float64)
    if not bool((torch.linalg.eigvalsh(0.5 * (I + I.transpose(-1, -2)))[:, 0] > 0).all()):
        raise ValueError(f"{where}: every link's inertia about its COM must be positive definite")
    if not bool((nm["com"].to(torch.float64).norm(dim=-1) < 2.0).all()):
        raise ValueError(f"{where}: a link's COM lies more than 2 m from its joint")
    model = with_inertials(panda, nm["mass"], nm["com"], nm["inertia"])
    M = model.mass_matrix(panda.q_home.to(torch.float64)[None])[0]
    if not bool(torch.linalg.eigvalsh(M)[0] > 0):
        raise ValueError(f"{where}: the mass matrix at home is not positive definite")
    return model
