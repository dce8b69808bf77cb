"""A video of a physics robot's task: a third-person view with the plan's arrows, beside the wrist camera.

Frames come from the engine's clock (`PhysicsWorld.on_step`): every `1 / fps` simulated seconds while
the arm moves, and a still of each look (the wrist frame PACA received) while it waits for a plan, so
the video shows the task as it happened in the world, not in wall time. MP4 (H.264) through imageio's
ffmpeg plugin, whose wheel carries its own ffmpeg.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

from apps.demo import label
from paca.scenes.camera import Camera, look_at
from proto import paca_pb2 as pb

HEIGHT = 360  # both panels' height in the video
LOOK_STILL_S = 1.0  # how long each look is shown


def third_person(mode: str, width: int = 480, height: int = HEIGHT) -> Camera:
    """A camera in front of the table, to the right of the arm, seeing the arm and every object."""
    f = (height / 2) / math.tan(math.radians(26))
    eye, target = (np.array([0.55, -0.75, 0.7]), np.array([-0.08, 0.0, 0.02])) if mode == "3dof" else \
        (np.array([0.6, -0.8, 0.75]), np.array([-0.08, 0.05, 0.0]))
    return Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2, look_at(eye, target))


def _pixel(camera: Camera, point: np.ndarray) -> tuple[int, int] | None:
    u, v, z = camera.project(point[None, :3])[0]
    return (round(u), round(v)) if z > 0 and abs(u) < 1e5 and abs(v) < 1e5 else None


class TaskVideo:
    """Collects the frames of one robot's task and writes them to `path` on `close()`."""

    def __init__(self, body, path: str | Path, fps: int = 8) -> None:
        self.body = body
        self.path = Path(path)
        self.fps = fps
        self.camera = third_person(body.mode)
        self._writer = None
        self.frames = 0
        self._still: np.ndarray | None = None
        self._holding_frames = 0
        self._next_t = 0.0
        self._moves: list[tuple[str, np.ndarray, np.ndarray]] = []  # word, pick, place (world)
        self._wrist: np.ndarray | None = None
        self.closed = False
        body.world.on_step.append(self._tick)
        body.on_plan.append(self._plan)
        body.on_look.append(self._look)

    def _plan(self, plan: pb.Plan, camera: Camera) -> None:
        self._moves = []
        for o in plan.objects:
            if o.within_tolerance or o.units != "m":
                continue
            pick = camera.table_from_camera @ np.array([o.pick.position.x, o.pick.position.y, o.pick.position.z, 1])
            place = camera.table_from_camera @ np.array([o.place.position.x, o.place.position.y,
                                                         o.place.position.z, 1])
            self._moves.append((o.word, pick[:3], place[:3]))

    def _look(self, rgb: np.ndarray, camera: Camera) -> None:
        self._wrist = np.ascontiguousarray(rgb)
        frame = self._compose("looking")
        for _ in range(round(LOOK_STILL_S * self.fps)):
            self._append(frame)

    def _tick(self) -> None:
        if self.body.world.sim_time_s >= self._next_t:
            self._next_t = self.body.world.sim_time_s + 1.0 / self.fps
            frame = self._compose(f"{self.body.arm.tool} arm, t = {self.body.world.sim_time_s:5.1f} s")
            if self._still is None or (self.body.arm.held is not None and self._holding_frames < self.fps):
                self._still = frame  # a second into the first carry: the picture of the task
                self._holding_frames += self.body.arm.held is not None
            self._append(frame)

    def _append(self, frame: np.ndarray) -> None:
        if self.closed:
            return
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=2, ffmpeg_log_level="error")
        self._writer.append_data(frame)
        self.frames += 1

    def _compose(self, caption: str) -> np.ndarray:
        view = np.ascontiguousarray(self.body.world.render(self.camera).rgb)
        for word, pick, place in self._moves:
            p, q = _pixel(self.camera, pick), _pixel(self.camera, place)
            if p is None or q is None:
                continue
            cv2.circle(view, p, 4, (255, 255, 0), -1)
            cv2.arrowedLine(view, p, q, (255, 255, 0), 2, cv2.LINE_AA, tipLength=0.12)
            cv2.putText(view, word, (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                        cv2.LINE_AA)
        label(view, caption, (8, 22), 0.55)
        wrist = self._wrist if self._wrist is not None else np.zeros((HEIGHT, HEIGHT, 3), np.uint8)
        w = round(wrist.shape[1] * HEIGHT / wrist.shape[0])
        wrist = cv2.resize(wrist, (w + (w % 2), HEIGHT), interpolation=cv2.INTER_AREA)
        label(wrist, "wrist camera (last look)", (8, 22), 0.55)
        return np.concatenate([view, wrist], axis=1)

    def close(self) -> Path | None:
        """Finish the file; None when no frame was taken."""
        if not self.closed:
            self.closed = True
            if self._tick in self.body.world.on_step:
                self.body.world.on_step.remove(self._tick)
            if self._writer is not None:
                self._writer.close()
        return self.path if self.frames else None

    def still(self) -> np.ndarray | None:
        """A frame of the first carry (the README shows one)."""
        return self._still
