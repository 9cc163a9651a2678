"""The simulated camera's renderer in a process of its own (no rclpy).

sim_hand's physics tick and the camera share one Python process. Rendered in a thread of that
process, a frame made the tick wait for the GIL at every hand-over between the render's OpenCV and
numpy calls, and the frame itself took 2-5 times longer than alone, so the yaw a frame showed was
tens of milliseconds old when it was published (docs/simulator.md, "Timing"). In a child process the
render runs on the other core at its own speed, and the parent's camera thread only waits on a pipe
(without the GIL) for the finished frame's bytes.

    renderer = RenderProcess(params, seed)      # CameraModel(params) and its noise rng in the child
    data = renderer.render(yaw, height)         # the BGR frame as bytes (height x width x 3)
    renderer.close()

The child's random stream is the one the in-process CameraModel had (numpy's default_rng([seed,
0xCA3])), so a seed gives the same frames in the same order. The child ends when close() is called,
when the parent's end of the pipe closes (the parent exited or was killed: EOF), or with the parent
(daemon process).
"""

from __future__ import annotations

import multiprocessing

CAMERA_RNG_STREAM = 0xCA3


class RenderError(RuntimeError):
    """The render process failed or is gone; the message says why."""


def _serve(conn, params, seed: int) -> None:
    import numpy as np

    from tic_hand_driver.camera_model import CameraModel

    camera = CameraModel(params)
    rng = np.random.default_rng([seed, CAMERA_RNG_STREAM])
    conn.send(("ready", None))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):          # the parent is gone
            return
        if request is None:
            return
        yaw, height = request
        try:
            conn.send(("ok", camera.render(yaw, height, rng).tobytes()))
        except (BrokenPipeError, OSError):
            return
        except Exception as error:  # noqa: BLE001 - reported to the parent, which logs it; the child goes on
            conn.send(("error", f"{type(error).__name__}: {error}"))


class RenderProcess:
    """CameraModel.render in a spawned child process (see the module docstring)."""

    def __init__(self, params, seed: int, start_timeout: float = 30.0):
        # spawn, not fork: the parent runs rclpy and DDS threads, which a forked child must not inherit
        context = multiprocessing.get_context("spawn")
        self._conn, child_conn = context.Pipe()
        self._process = context.Process(target=_serve, args=(child_conn, params, int(seed)),
                                        name="sim_camera_render", daemon=True)
        self._process.start()
        child_conn.close()
        if not self._conn.poll(start_timeout):
            self.close()
            raise RenderError(f"the camera render process did not start within {start_timeout:g} s")
        try:
            self._conn.recv()
        except EOFError:
            raise RenderError(f"the camera render process exited at start (exit code {self._process.exitcode}); "
                              "run the camera in-process to see its error: CameraModel(params)") from None

    def render(self, yaw: float, height: float) -> bytes:
        try:
            self._conn.send((float(yaw), float(height)))
            status, payload = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError):
            raise RenderError(f"the camera render process is gone (exit code {self._process.exitcode})") from None
        if status != "ok":
            raise RenderError(payload)
        return payload

    def close(self, timeout: float = 2.0) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._process.join(timeout)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout)
        self._conn.close()
