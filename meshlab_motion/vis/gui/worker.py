"""Reconstructions in the background: a child process per job, with progress and a real cancel.

The window must stay responsive while the method runs for seconds (horse-gallop: about 4 s in memory,
about 20 s for a coded file here), and Cancel must stop it now rather than at the next stage: so the
job runs :func:`meshlab_motion.vis.gui.state.compute` in a child process (``forkserver``: a clean process
that never saw the window's OpenGL context, forked fast from a server that has the package imported),
which sends its stage names and then its result through a pipe. Cancel terminates that child (by its
own handle; nothing else is touched). The previous result stays shown until the new one arrives.
"""

from __future__ import annotations

import multiprocessing as mp
import time

from .state import STAGES_FACTOR, STAGES_FILE, Settings, error_line


def _child(conn, anim, settings: Settings) -> None:  # runs in the child process
    from .state import compute

    try:
        res = compute(anim, settings, progress=lambda stage: conn.send(("stage", stage)))
        res.anim = None  # the parent has it; do not send the frames back twice
        conn.send(("done", res))
    except Exception as exc:  # noqa: BLE001 - every failure becomes the panel's one line
        conn.send(("error", error_line(exc)))
    finally:
        conn.close()


class Job:
    """One background reconstruction of ``anim`` with ``settings``.

    :meth:`poll` (call it every frame) returns ``("running", fraction, stage)``,
    ``("done", Result)``, ``("error", line)`` or ``("cancelled", None)``; after a terminal state the job
    is finished. Use :meth:`cancel` to stop it.
    """

    _ctx = None

    @classmethod
    def context(cls):
        if cls._ctx is None:
            methods = mp.get_all_start_methods()
            cls._ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
            if cls._ctx.get_start_method() == "forkserver":
                cls._ctx.set_forkserver_preload(["meshlab_motion.vis.gui.state", "meshlab_motion.method",
                                                 "meshlab_motion.codec"])
        return cls._ctx

    def __init__(self, anim, settings: Settings):
        ctx = self.context()
        self.settings = settings
        self.stages = STAGES_FACTOR if settings.codec == "off" else STAGES_FILE
        self.stage = "start"
        self.started = time.monotonic()
        self.finished = False
        recv, send = ctx.Pipe(duplex=False)
        self._conn = recv
        self._proc = ctx.Process(target=_child, args=(send, anim, settings), daemon=True,
                                 name="meshlab-motion reconstruct")
        self._proc.start()
        send.close()

    @property
    def fraction(self) -> float:
        if self.stage in self.stages:
            return (self.stages.index(self.stage) + 0.5) / len(self.stages)
        return 0.0

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def poll(self):
        if self.finished:
            raise RuntimeError("job already finished")
        try:
            while self._conn.poll():
                kind, payload = self._conn.recv()
                if kind == "stage":
                    self.stage = payload
                    continue
                self._end()
                return (kind, payload)
        except (EOFError, OSError):
            self._end()
            code = self._proc.exitcode
            return ("error", f"meshlab-motion: error: the reconstruction process died (exit status {code})")
        if not self._proc.is_alive() and not self._conn.poll():
            self._end()
            return ("error", "meshlab-motion: error: the reconstruction process died "
                             f"(exit status {self._proc.exitcode})")
        return ("running", self.fraction, self.stage)

    def wait(self, timeout: float | None = None):
        """Block until the job ends (for scripts and tests); returns what :meth:`poll` returns."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            state = self.poll()
            if state[0] != "running":
                return state
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                self.cancel()
                return ("error", f"meshlab-motion: error: reconstruction did not finish in {timeout:g} s")
            self._conn.poll(0.05 if left is None else min(0.05, left))

    def cancel(self):
        if self.finished:
            return ("cancelled", None)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=3)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=3)
        self._end()
        return ("cancelled", None)

    def _end(self):
        self.finished = True
        try:
            self._conn.close()
        except OSError:
            pass
        self._proc.join(timeout=5)
