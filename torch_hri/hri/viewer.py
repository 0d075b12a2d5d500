"""``torch-hri demo --viewer``: the double loop live in MuJoCo's passive viewer, a person pushing the robot.

The session is a :class:`~torch_hri.hri.live.LiveHooks` of :meth:`DoubleLoop.run
<torch_hri.hri.double_loop.DoubleLoop.run>` (its module docstring has the rules): the batch demo's phases, engine
and sensors, paced to real time, with

- **the person**: MuJoCo's mouse perturbation (double-click a body to select it, then Ctrl + right-drag). The
  viewer does not apply the perturbation itself (the passive viewer leaves ``xfrc_applied`` to the program): the
  drag is the human of the batch demo. Its anchor, the mouse point moved to the TCP (``refpos`` minus the grabbed
  point plus the TCP, so the spring's stretch is the drag), is the human's intended position x_d = G1 s1, and
  the force is the human's spring-damper with ``human.stiffness`` and ``human.damping``, applied to the plant at
  the TCP and measured by the sensor model; the optimum K* is the batch demo's. Without a drag nobody touches the
  robot, unless ``human.scripted`` is true (the batch demo's scripted human, for tests and unattended runs; a
  drag then takes over its target);
- **keys** (shown on screen): ``N`` a new collect / learn / apply cycle from the next episode, ``Esc`` quit
  (the results are written either way);
- **an overlay**: the phase and time, the learned damping and stiffness per axis beside the optimum, the smallest
  barrier margin so far, the interaction force, and a message when the collected data cannot support the
  estimate (an axis whose solve did not converge or whose law is not reliable keeps the behaviour law);
- **pacing**: the loop sleeps to real time every frame period (1/60 s) of simulated time and draws a frame every
  1/60 s of wall time; :meth:`ViewerSession.pacing` counts the steps that finished late, the pacing points later
  than a frame period and the slips (a lag over
  :data:`SLIP_S` dropped rather than caught up, e.g. while the solve holds the interpreter).

Headless (CI, the tests): under ``xvfb-run`` with Mesa's software GL.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from .admittance import AXES, impedance_from_gain
from .live import LiveRecord, Recorder
from .outer_learning import true_outer_model
from .config import resolved_gamma

__all__ = ["ViewerSession", "display_error", "SLIP_S", "OVERLAY_PERIOD_S", "KEY_NEW_CYCLE", "KEY_QUIT"]

#: a lag behind real time above this is dropped (the clock is reset), not caught up at full speed [s]
SLIP_S = 0.1
#: the overlay's text is refreshed at most this often [s of wall time] (a person reads it at a few Hz)
OVERLAY_PERIOD_S = 0.25
#: GLFW key codes of the session's keys
KEY_NEW_CYCLE, KEY_QUIT = ord("N"), 256
_PHASES = ("collect", "learn", "apply")


def display_error() -> Optional[str]:
    """The one-line reason a viewer cannot open here (no display), or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return ("--viewer: no display (DISPLAY is not set); run it in a desktop session, or headless under a "
                "virtual display: xvfb-run -a torch-hri demo --viewer ...")
    return None


class ViewerSession(Recorder):
    """A live session in the passive viewer (module docstring); records itself into :attr:`record`.

    Args:
        loop: the :class:`DoubleLoop` (its plant's MuJoCo model and data are shown).
        record: where the session's anchors, switch steps and cycles go.
        scripted: the scripted human acts too (``human.scripted``).
        realtime: pace the loop to real time (False: as fast as it goes; tests).
        frame_hz: frames (sync, overlay, perturbation read) per wall-clock second, and pacing points per simulated one.
        driver: ``driver(session, k)`` called at every frame before the perturbation is read (tests drive the
            perturbation through :attr:`handle`'s ``perturb`` with it).
        launch: the viewer's launcher (``mujoco.viewer.launch_passive``; tests may pass another).
    """

    def __init__(self, loop, record: LiveRecord, *, scripted: bool, realtime: bool = True, frame_hz: float = 60.0,
                 driver: Callable[["ViewerSession", int], None] | None = None, launch=None) -> None:
        super().__init__(record)
        why = display_error()
        if why is not None:
            raise RuntimeError(why)
        import mujoco
        import mujoco.viewer

        self.mujoco = mujoco
        self.scripted = bool(scripted)
        self.realtime = bool(realtime)
        self.frame_every = max(1, int(round(1.0 / (frame_hz * loop.dt))))
        self.driver = driver
        self.loop = loop
        self.model, self.data = loop.plant.models[0], loop.plant.datas[0]
        self._quit = self._restart = False
        self.message = ""
        self.learned_imp = None
        self.min_margin = float("inf")
        self.late_steps = self.late_frames = self.slips = self.frames = self.checks = 0
        self.max_lag_s = 0.0
        self.load_start = os.getloadavg() if hasattr(os, "getloadavg") else None
        o = loop.cfg.outer
        model = true_outer_model(loop.cfg)
        from ..outer.riccati import solve_discounted_dare

        g = torch.full((3,), resolved_gamma(o), dtype=torch.float64)
        self.optimum = impedance_from_gain(solve_discounted_dare(model.A, model.B, model.state_cost(), model.R, g).K)
        launch = launch if launch is not None else mujoco.viewer.launch_passive
        self.handle = launch(self.model, self.data, key_callback=self._key, show_left_ui=False, show_right_ui=False)
        cam = self.handle.cam
        cam.lookat[:] = [0.45, 0.0, 0.45]
        cam.distance, cam.azimuth, cam.elevation = 1.9, 150.0, -20.0

    # ------------------------------------------------------------------ hooks of DoubleLoop.run
    def _key(self, key: int) -> None:
        if key == KEY_QUIT:
            self._quit = True
        elif key == KEY_NEW_CYCLE:
            self._restart = True

    def start(self, loop, p_home: torch.Tensor) -> None:
        """Before the first step: the real-time clock starts."""
        super().start(loop, p_home)
        self.t0 = self._last_frame = time.perf_counter()
        self._last_text = -float("inf")
        self.k_clock = 0  # the step whose end the clock's origin t0 stands for (moved by a slip)

    def restart_requested(self, k: int) -> bool:
        """True once after the person pressed N."""
        if self._restart:
            self._restart = False
            return True
        return False

    def on_restart(self, k: int) -> None:
        """A new cycle: the overlay says so and forgets the learned impedance."""
        super().on_restart(k)
        self.learned_imp = None
        self.message = f"new cycle at t = {k * self.loop.dt:.1f} s: collecting"

    def on_learned(self, learned) -> None:
        """Phase 2 done (in the solve's thread): the overlay's learned impedance, and the message when an axis's data cannot support the estimate."""
        self.learned_imp = impedance_from_gain(learned.metrics.K_rec)
        bad = []
        for a, v in enumerate(learned.assessment):
            if not v.converged or not v.reliable:
                bad.append(f"{AXES[a]}: {'; '.join(v.reasons) or 'the solve did not converge'}")
        self.message = ("the collected data cannot support the estimate on " + " | ".join(bad)
                        + " (that axis keeps the behaviour law)") if bad else ""

    def on_switch(self, k: int) -> None:
        """The learned law took over at step k (recorded, shown)."""
        super().on_switch(k)
        if not self.message:
            self.message = f"learned law applied at t = {k * self.loop.dt:.3f} s"

    def stop_requested(self) -> bool:
        """Esc pressed or the window closed."""
        return self._quit or not self.handle.is_running()

    def after_step(self, k: int, phase: int, out) -> None:
        """Record the step; every frame period of simulated time, pace to real time; every frame period of wall time,
        a frame: drive (tests), read the perturbation, draw the overlay, sync. Frames follow the wall clock, so a
        slow renderer (software GL) costs frames, not simulated time."""
        super().after_step(k, phase, out)
        self.min_margin = min(self.min_margin, float(out.margin.min()))
        dt = self.loop.dt
        now = time.perf_counter()
        lag = (now - self.t0) - (k + 1 - self.k_clock) * dt
        if lag > 1e-3:
            self.late_steps += 1
        self.max_lag_s = max(self.max_lag_s, lag)
        period = self.frame_every * dt
        if now - self._last_frame >= period:
            self._last_frame = now
            self.frames += 1
            if self.driver is not None:
                self.driver(self, k)
            self._read_perturbation(out)
            if now - self._last_text >= OVERLAY_PERIOD_S:
                # set_texts waits for the renderer's lock, which a software renderer holds for a whole frame
                self._last_text = now
                self.handle.set_texts(self._overlay(k, phase, out))
            self.handle.sync()
        if (k + 1) % self.frame_every:
            return
        self.checks += 1
        if lag > period:
            self.late_frames += 1
        if self.realtime:
            lag = (time.perf_counter() - self.t0) - (k + 1 - self.k_clock) * dt
            if lag < 0:
                time.sleep(-lag)
            elif lag > SLIP_S:  # far behind (a stall): start the clock again here rather than rush to catch up
                self.slips += 1
                self.t0, self.k_clock = time.perf_counter(), k + 1

    def physics_lock(self):
        """The viewer's lock around MuJoCo's step: its render thread reads the same MjData."""
        return self.handle.lock()

    # ------------------------------------------------------------------ the person and the screen
    def _read_perturbation(self, out) -> None:
        mj = self.mujoco
        with self.handle.lock():
            pert = self.handle.perturb
            active = bool(int(pert.active) & int(mj.mjtPertBit.mjPERT_TRANSLATE)) and int(pert.select) > 0
            if not active:
                self._anchor = None
                return
            bid = int(pert.select)
            grab = self.data.xpos[bid] + self.data.xmat[bid].reshape(3, 3) @ np.asarray(pert.localpos)
            stretch = np.asarray(pert.refpos) - grab
        tcp = out.x[0].to(torch.float64)  # the TCP from home, this step
        self._anchor = tcp + torch.as_tensor(stretch, dtype=torch.float64)

    def _overlay(self, k: int, phase: int, out) -> list:
        mj = self.mujoco
        dt, sch = self.loop.dt, self.loop.schedule
        opt = self.optimum
        lrn = self.learned_imp
        fmt = lambda v: " / ".join(f"{float(x):6.1f}" for x in v)  # noqa: E731
        held = "held" if self._anchor is not None else ("scripted human" if self.scripted else "nobody")
        labels = ["phase", "damping x/y/z [N s/m]", "stiffness x/y/z [N/m]", "min barrier margin", "force x/y/z [N]",
                  "human"]
        values = [f"{_PHASES[phase]}   t = {(k + 1) * dt:6.2f} s of {sch.total * dt:.0f}",
                  f"learned {fmt(lrn.damping) if lrn is not None else '  (learning pending)'}   optimum {fmt(opt.damping)}",
                  f"learned {fmt(lrn.stiffness) if lrn is not None else '  (learning pending)'}   optimum {fmt(opt.stiffness)}",
                  f"{self.min_margin:.3f} rad", fmt(out.F[0]), held]
        texts = [(None, mj.mjtGridPos.mjGRID_TOPLEFT, "\n".join(labels), "\n".join(values)),
                 (None, mj.mjtGridPos.mjGRID_BOTTOMLEFT, "Ctrl + right-drag: push the robot   N: new cycle   Esc: quit",
                  "")]
        if self.message:
            texts.append((None, mj.mjtGridPos.mjGRID_TOPRIGHT, self.message, ""))
        return texts

    def screenshot(self, path: str | Path) -> Optional[Path]:
        """Save the X display's screen (cropped to what is drawn) as a PNG; None where it cannot be grabbed. The grab
        runs in a child process: an X connection of Pillow's in this process, beside the viewer's GL context,
        crashes the interpreter at exit."""
        code = ("import sys; from PIL import ImageGrab; img = ImageGrab.grab(xdisplay=sys.argv[2]); box = img.getbbox(); "
                "(img.crop(box) if box else img).save(sys.argv[1])")
        try:
            subprocess.run([sys.executable, "-c", code, str(path), os.environ.get("DISPLAY", "")], check=True,
                           capture_output=True, timeout=30)
        except (OSError, subprocess.SubprocessError):  # no X display or no XCB support in Pillow: no picture
            return None
        return Path(path)

    def pacing(self) -> dict:
        """How the loop kept to real time: ``frames`` drawn, ``checks`` (pacing points, one per frame period of
        simulated time), ``late_frames`` (checks at which the loop was more than a frame period behind real time),
        ``late_steps`` (steps that ended more than 1 ms after their real-time instant), ``slips``, ``max_lag_s``,
        ``realtime`` and the machine's 1-minute load at the start and the end."""
        load_end = os.getloadavg() if hasattr(os, "getloadavg") else None
        return {"realtime": self.realtime, "frames": self.frames, "checks": self.checks, "late_frames": self.late_frames,
                "late_steps": self.late_steps, "steps": self.record.steps, "slips": self.slips,
                "max_lag_s": self.max_lag_s, "frame_period_s": self.frame_every * self.loop.dt,
                "load_1min": [self.load_start[0] if self.load_start else None, load_end[0] if load_end else None]}

    def close(self) -> None:
        """Close the window and wait for its thread (a clean exit of the GL context)."""
        try:
            self.handle.close()
            for _ in range(100):
                if not self.handle.is_running():
                    break
                time.sleep(0.02)
        except Exception:  # already closed by the person
            pass
