"""RunViewer: one recorded run in the browser. The hand and object as simulated (mjviser on the
recording's MuJoCo model), each finger's push on the object as an arrow, a time slider over
the 50 Hz samples with the failing moment marked on it and in the scene, and the verdict."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import numpy as np
import viser
from mjviser import ViserMujocoScene

from planner.export.files import read_plan_file
from planner.export.types import FileError, PlanFile
from planner.validate.replay import Replay

ARROW_M_PER_N = 0.01  # an arrow is 1 cm long per newton of normal force
ARROW_RGB = (230, 30, 30)
FAILURE_RGB = (230, 30, 30)
PLAY_SPEED = 0.5  # played at half speed: a regrasp lasts a few seconds


class RunViewer:
    """Serves ``plan``'s recording on ``host``:``port`` (0: any free port) until close()."""

    def __init__(self, plan: PlanFile, host: str = "127.0.0.1", port: int = 8080, source: str = "file") -> None:
        if plan.recording is None:
            raise FileError(source, "holds no recording of a validated run: write one with plan ... --validate --out FILE.mcap")
        self.recording = r = plan.recording
        self.replay = Replay(r, source)
        self.server = viser.ViserServer(host=host, port=port, label="regrasp run", verbose=False)
        # The scene's gravity is +z (the palm faces down): viser's up is therefore -z.
        self.server.scene.set_up_direction("-z")
        self.scene = ViserMujocoScene(self.server, self.replay.model, num_envs=1)
        self.scene.camera_tracking_enabled = False  # a finger link would drag the view along
        self.server.initial_camera.position = (0.04, 0.17, 0.0)
        self.server.initial_camera.look_at = (0.03, -0.01, 0.04)
        v = r.verdict
        self.failure_index = None if v.held else r.index_at(v.failure_time_s)
        self._lock = threading.Lock()
        self._build_gui(plan)
        self.show(self.failure_index if self.failure_index is not None else 0)
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, daemon=True)
        self._player.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def _build_gui(self, plan: PlanFile) -> None:
        r, v = self.recording, self.recording.verdict
        gui = self.server.gui
        verdict = "**held**" if v.held else (
            f"**failed: {v.failed_rule}** at waypoint {v.failing_step}, t = {v.failure_time_s:.2f} s  \n{v.reason}"
        )
        gui.add_markdown(f"### {plan.hand}: run {r.run} of {v.runs} ({v.held_runs} held)\n{verdict}")
        end_s = float(r.times_s[-1])
        marks = [(0.0, "0 s")]
        if self.failure_index is not None:
            marks.append((round(float(r.times_s[self.failure_index]), 2), f"✕ {v.failed_rule}"))
        else:
            marks.append((round(end_s, 2), f"{end_s:.1f} s"))
        self.slider = gui.add_slider("time (s)", min=0.0, max=round(end_s, 2), step=r.sample_s,
                                     initial_value=round(float(r.times_s[self.failure_index or 0]), 2), marks=tuple(marks))
        self.play = gui.add_checkbox("play", initial_value=False)
        jump = gui.add_button("go to the failure" if self.failure_index is not None else "go to the end")
        self.readout = gui.add_markdown("")

        @self.slider.on_update
        def _(_event) -> None:
            self.show(r.index_at(float(self.slider.value)))

        @self.play.on_update
        def _(_event) -> None:
            (self._playing.set if self.play.value else self._playing.clear)()

        @jump.on_click
        def _(_event) -> None:
            self.slider.value = round(float(r.times_s[self.failure_index if self.failure_index is not None else -1]), 2)

        if self.failure_index is not None:
            k = self.failure_index
            self.server.scene.add_icosphere(
                "/failure", radius=1.25 * self.replay.object_radius_m, color=FAILURE_RGB, opacity=0.2,
                position=tuple(r.object_position_m[k]),
            )
            self.server.scene.add_label("/failure/label", f"{v.failed_rule} at {v.failure_time_s:.2f} s", position=(0.0, 0.0, -0.02))

    def show(self, k: int) -> None:
        """Draw sample ``k``: the posed scene, the contact arrows, the readout."""
        r = self.recording
        with self._lock:
            self.scene.update_from_mjdata(self.replay.pose(k))
            touching = r.normal_force_n[k] > 0
            touching &= np.all(np.isfinite(r.contact_point_m[k]), axis=1)
            tips = r.contact_point_m[k][touching]
            lengths = r.normal_force_n[k][touching, None] * ARROW_M_PER_N
            # Each arrow ends where the finger touches and points the way it pushes the object.
            starts = tips - r.contact_normal[k][touching] * lengths
            if tips.shape[0]:
                self.server.scene.add_arrows(
                    "/contacts", points=np.stack([starts, tips], axis=1), colors=ARROW_RGB,
                    shaft_radius=0.0012, head_radius=0.0025, head_length=0.004,
                )
            else:
                self.server.scene.add_arrows("/contacts", points=np.zeros((0, 2, 3)), colors=ARROW_RGB)
            forces = ", ".join(f"{f} {n:.2f} N" for f, n in zip(r.fingers, r.normal_force_n[k]) if n > 0) or "no finger touches"
            marker = " (failing moment)" if k == self.failure_index else ""
            self.readout.content = f"t = {r.times_s[k]:.2f} s{marker}  \n{forces}"

    def _play(self) -> None:
        r = self.recording
        while not self._stop.is_set():
            if not self._playing.wait(timeout=0.2):
                continue
            k = r.index_at(float(self.slider.value)) + 1
            if k >= len(r.times_s):
                k = 0
            self.slider.value = round(float(r.times_s[k]), 2)
            time.sleep(r.sample_s / PLAY_SPEED)

    def close(self) -> None:
        self._stop.set()
        self.server.stop()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def serve_until_interrupted(path: Path, host: str = "127.0.0.1", port: int = 8080) -> int:
    """``planner.cli view``: serve the file's recorded run, print the URL, return 0 on Ctrl-C
    (SIGINT) or SIGTERM."""
    viewer = RunViewer(read_plan_file(path), host, port, str(path))
    # Ctrl-C even where the shell started it in the background (SIGINT ignored), and SIGTERM the
    # same way, so a supervisor or a test can stop it cleanly.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    print(f"viewer of {path}: http://{shown}:{viewer.port}/ (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    print("viewer stopped", flush=True)
    return 0
