"""A person in the loop: the hooks a live session gives :meth:`DoubleLoop.run`, and its record and replay.

A live session (the MuJoCo viewer of :mod:`torch_hri.hri.viewer`) runs the batch demo's loop, phases and engine,
with four differences, all through a :class:`LiveHooks` object passed as ``run(live=...)``:

- **the human**: at each step ``human(k, s)`` may replace the human's intended position x_d = G1 s1 by a point the
  person holds (the mouse perturbation's anchor, per axis, from home) and says whether anybody holds the TCP at all
  (the factor on the human's force, 1 or 0). The human's force is then the batch demo's spring-damper,
  F_h = clip(K_h (x_d − x) + D_h (ẋ_d − ẋ), ±max_force) with ẋ_d = G1 F1 s1, on the plant, measured by the sensor
  model like any contact force (wrist sensor or joint-torque estimate): nothing goes around the sensor, and the
  optimum K* is the batch demo's;
- **the solve** runs in a background thread (``background_solve``), so neither the 1 kHz loop nor the viewer
  stops; the learned law takes over at the first step at or after the end of the learn phase at which the solve has
  finished (``may_switch``), and that step is recorded;
- **cycles**: the person may ask for a new collect / learn / apply cycle (``restart_requested``); it starts at the
  next episode boundary, with the behaviour law and no data, the robot where it is;
- **the end**: the session stops when its phases end or when the person quits (``stop_requested``).

:class:`LiveRecord` keeps what the person did (the held anchor at every step it was held, the steps at which a cycle
started, the switch steps, the last step) with the config and the engine, as JSON (never pickled: a record is a
user's file). :class:`RecordReplay` replays it without a viewer: the same anchors at the same steps, the solve in the
foreground, the switches at the recorded steps, so a deterministic engine gives the live run's numbers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from pathlib import Path
from typing import Optional

import torch

from ..io import atomic_write_json

__all__ = ["LiveHooks", "LiveRecord", "RecordReplay", "RECORD_FORMAT", "load_record"]

RECORD_FORMAT = "torch_hri.live/1"
#: a record holds one row per held step (~40 bytes): an hour at 1 kHz is ~150 MB; anything larger is refused
MAX_RECORD_BYTES = 256 * 2**20


class LiveHooks:
    """What :meth:`DoubleLoop.run` asks a live session (module docstring); this base class is a session nobody
    touches: the scripted human, the batch demo's switch, no cycles, no early stop."""

    #: solve phase 2 in a background thread (the loop goes on meanwhile)
    background_solve = False

    def start(self, loop, p_home: torch.Tensor) -> None:
        """Before the first step: the loop and the home TCP position (1, 3) [world]."""

    def human(self, k: int, s: torch.Tensor) -> tuple[torch.Tensor, float]:
        """(s (1, 3, 2) for this step, the factor on the human's force) at step k from the exosystem's s."""
        return s, 1.0

    def may_switch(self, k: int, due: bool, solved: bool) -> bool:
        """Whether the learned law takes over at step k, asked at every step from the end of the learn phase on
        until it does: ``due`` (this is the learn phase's last step) and ``solved`` (the solve has finished). A
        live session switches as soon as the solve is done, however late (the batch demo solves in the foreground,
        so it is done when due)."""
        return solved

    def physics_lock(self):
        """A context manager held around MuJoCo's step (a viewer's lock: its render thread reads the same data)."""
        return contextlib.nullcontext()

    def on_switch(self, k: int) -> None:
        """The learned law took over at step k."""

    def restart_requested(self, k: int) -> bool:
        """At an episode boundary k: start a new collect / learn / apply cycle here?"""
        return False

    def on_restart(self, k: int) -> None:
        """A new cycle started at step k."""

    def after_step(self, k: int, phase: int, out) -> None:
        """After step k (its :class:`~torch_hri.hri.engine.StepOut`) and MuJoCo's step."""

    def stop_requested(self) -> bool:
        """End the session after this step?"""
        return False

    def on_learned(self, learned) -> None:
        """Phase 2 finished (in the solve's thread when ``background_solve``)."""


@dataclasses.dataclass
class LiveRecord:
    """What a live session did (module docstring). ``anchors``: {step: [x, y, z]} the held anchor from home [m],
    at every step it was held; ``cycle_starts``, ``switch_steps``: steps; ``steps``: how many ran; ``config``: the
    session's config as a dict; ``engine``: the engine that ran it."""

    config: dict
    engine: str
    steps: int = 0
    anchors: dict = dataclasses.field(default_factory=dict)
    cycle_starts: list = dataclasses.field(default_factory=list)
    switch_steps: list = dataclasses.field(default_factory=list)
    completed: bool = True

    def save(self, path: str | Path) -> None:
        """Write the record as JSON (atomically). ``completed`` false: the session ended on an error (the record
        replays up to it)."""
        atomic_write_json({"format": RECORD_FORMAT, "config": self.config, "engine": self.engine, "steps": self.steps,
                           "completed": bool(self.completed),
                           "cycle_starts": self.cycle_starts, "switch_steps": self.switch_steps,
                           "anchors": [[int(k)] + [float(v) for v in a] for k, a in sorted(self.anchors.items())]},
                          Path(path))


def _bad(path, what: str) -> ValueError:
    return ValueError(f"--replay: '{path}' {what}")


def load_record(path: str | Path) -> LiveRecord:
    """The :class:`LiveRecord` in the JSON file at ``path``, checked key by key (one-line ValueError naming the file
    and the key); nothing is executed or unpickled."""
    p = Path(path)
    if not p.is_file():
        raise _bad(path, "is not a file")
    if p.stat().st_size > MAX_RECORD_BYTES:
        raise _bad(path, f"is larger than {MAX_RECORD_BYTES // 2**20} MiB; a session record is far smaller")
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        raise _bad(path, f"is not a JSON session record ({type(e).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != RECORD_FORMAT:
        raise _bad(path, f"is not a session record: expected format '{RECORD_FORMAT}'")
    for key, typ in (("config", dict), ("engine", str), ("steps", int), ("cycle_starts", list), ("switch_steps", list),
                     ("anchors", list)):
        if not isinstance(data.get(key), typ) or isinstance(data.get(key), bool):
            raise _bad(path, f"key '{key}': expected {typ.__name__}")
    steps = data["steps"]
    if steps < 1:
        raise _bad(path, f"key 'steps': expected >= 1, got {steps}")
    for key in ("cycle_starts", "switch_steps"):
        v = data[key]
        if not all(isinstance(k, int) and not isinstance(k, bool) and 0 <= k < steps for k in v) or v != sorted(set(v)):
            raise _bad(path, f"key '{key}': expected increasing step indices in [0, {steps})")
    anchors = {}
    for row in data["anchors"]:
        ok = (isinstance(row, list) and len(row) == 4 and isinstance(row[0], int) and not isinstance(row[0], bool)
              and 0 <= row[0] < steps and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                              and math.isfinite(v) for v in row[1:]))
        if not ok or row[0] in anchors:
            raise _bad(path, f"key 'anchors': expected distinct rows [step, x, y, z] with finite numbers, got {row!r:.80}")
        anchors[row[0]] = [float(v) for v in row[1:]]
    completed = data.get("completed", True)
    if not isinstance(completed, bool):
        raise _bad(path, "key 'completed': expected true or false")
    return LiveRecord(data["config"], data["engine"], steps, anchors, list(data["cycle_starts"]),
                      list(data["switch_steps"]), completed)


class Recorder(LiveHooks):
    """Base of a live session that records itself into :attr:`record` (the viewer's)."""

    background_solve = True

    def __init__(self, record: LiveRecord) -> None:
        self.record = record
        self._anchor: Optional[torch.Tensor] = None  # (3,) from home, or None: nobody holds the robot
        self.scripted = True

    def start(self, loop, p_home: torch.Tensor) -> None:
        self.loop = loop
        self.p_home = p_home
        self.G1 = float(loop.cfg.outer.G1)

    def human(self, k: int, s: torch.Tensor) -> tuple[torch.Tensor, float]:
        a = self._anchor
        if a is None:
            return s, (1.0 if self.scripted else 0.0)
        self.record.anchors[k] = a.tolist()
        s = s.clone()
        s[0, :, 0] = a / self.G1  # x_d = G1 s1 is the held point
        return s, 1.0

    def on_switch(self, k: int) -> None:
        self.record.switch_steps.append(k)

    def on_restart(self, k: int) -> None:
        self.record.cycle_starts.append(k)

    def after_step(self, k: int, phase: int, out) -> None:
        self.record.steps = k + 1


class RecordReplay(LiveHooks):
    """A :class:`LiveRecord` replayed without a viewer (module docstring): the solve in the foreground, the switches
    and cycles at the recorded steps, the held anchors at theirs, the scripted human as the session had it."""

    def __init__(self, record: LiveRecord, scripted: bool) -> None:
        self.record = record
        self.scripted = scripted
        self._switches = set(record.switch_steps)
        self._restarts = set(record.cycle_starts)
        self._last = record.steps - 1
        self._stop = False
        self.switched: list = []  # what the replay did, to compare with the record (check())
        self.restarted: list = []

    def start(self, loop, p_home: torch.Tensor) -> None:
        """Before the first step: the loop's G1 (the anchor is x_d = G1 s1)."""
        self.G1 = float(loop.cfg.outer.G1)

    def human(self, k: int, s: torch.Tensor) -> tuple[torch.Tensor, float]:
        """The recorded anchor as the human's target where the person held the robot, else the session's human."""
        a = self.record.anchors.get(k)
        if a is None:
            return s, (1.0 if self.scripted else 0.0)
        s = s.clone()
        s[0, :, 0] = torch.tensor(a, dtype=s.dtype) / self.G1
        return s, 1.0

    def may_switch(self, k: int, due: bool, solved: bool) -> bool:
        """At the recorded switch steps only (the solve ran in the foreground, so it is done)."""
        if k in self._switches and not solved:
            raise RuntimeError(f"replay: the record switches to the learned law at step {k}, before its solve")
        return k in self._switches

    def restart_requested(self, k: int) -> bool:
        """At the recorded cycle starts."""
        return k in self._restarts

    def on_switch(self, k: int) -> None:
        """Keep the step (:meth:`check`)."""
        self.switched.append(k)

    def on_restart(self, k: int) -> None:
        """Keep the step (:meth:`check`)."""
        self.restarted.append(k)

    def check(self, steps: int) -> None:
        """After the run: the replay switched and restarted at the recorded steps and ran as many; else a one-line
        RuntimeError (a record whose steps the schedule cannot honour, e.g. a switch before the learn phase's end
        or a cycle start off an episode boundary)."""
        for what, done, want in (("switch_steps", self.switched, self.record.switch_steps),
                                 ("cycle_starts", self.restarted, self.record.cycle_starts)):
            if done != want:
                raise RuntimeError(f"replay: the record's {what} {want[:6]} could not be followed (the replay did "
                                   f"{done[:6]}); the record does not fit its config's schedule")
        if steps != self.record.steps:
            raise RuntimeError(f"replay: the record has {self.record.steps} steps, the replay ran {steps}")

    def after_step(self, k: int, phase: int, out) -> None:
        """Stop after the record's last step."""
        self._stop = k >= self._last

    def stop_requested(self) -> bool:
        """After the record's last step."""
        return self._stop
