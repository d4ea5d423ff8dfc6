"""Offscreen video of a flight: MuJoCo's renderer (EGL or OSMesa, no display or GPU needed) with a
camera following the vehicle and the end-effector target drawn as a red sphere (`ee_target` site)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from sitl.frames import vec_ned_to_world


class VideoRecorder:
    def __init__(self, path: Path, plant, fps: int = 30, width: int = 640, height: int = 480):
        import imageio.v2 as iio

        self.plant = plant
        self.period_us = int(1e6 / fps)
        self._next_us = 0
        m = plant.model
        self.renderer = mujoco.Renderer(m, height, width)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 2.2, 135.0, -18.0
        self._target_site = m.site("ee_target").id
        self._body = m.body("pelican").id
        self.writer = iio.get_writer(str(path), fps=fps, codec="libx264", macro_block_size=8, quality=7)
        self.frames = 0

    def __call__(self, t_us: int, target_ned_m) -> None:
        if t_us < self._next_us:
            return
        self._next_us = t_us + self.period_us
        m, d = self.plant.model, self.plant.data
        if target_ned_m is not None:
            m.site_pos[self._target_site] = vec_ned_to_world(target_ned_m)
        self.cam.lookat[:] = d.xpos[self._body]
        self.renderer.update_scene(d, camera=self.cam)
        self.writer.append_data(np.asarray(self.renderer.render()))
        self.frames += 1

    def close(self) -> None:
        self.writer.close()
        self.renderer.close()
