"""Field of view: an endoscope-holder arm keeps the instruments' tips in its image.

For a camera arm (its tool a laparoscope, :data:`app.model.robot.TOOLS`) with the
camera frame ``C`` (origin ``o`` at the lens, optical axis ``z_C``, rotation
``R``) and the midpoint ``m`` of the followed tips, let ``r = m - o``, ``d = |r|``,
``u = r / d`` and ``u_C = R^T u`` (the midpoint's direction in the camera frame).
Four rows, over the camera arm's own joints only (the instruments' motion is
their operators', not the camera's to use):

- *pointing* (2 rows): ``s = (u_C.x, u_C.y)``, zero when the axis passes through
  ``m``.  With the lens's world-aligned twist ``(v, w) = J dq`` and ``m`` held,
  ``du/dt = -(I - u u^T) v / d`` and ``dR/dt = [w]x R``, so
  ``d u_C/dt = R^T ([u]x w - (I - u u^T) v / d)``;
- *distance* (1 row): ``s = d``, ``dd/dt = -u^T v``; the band's lower end rises
  to ``max_i |t_i - m| / tan(fov/2 - margin)`` (zoom out until the tip farthest
  from the midpoint fits);
- *roll* (1 row): ``s = x_C . e_z`` (the image's horizontal axis stays horizontal,
  i.e. the picture upright), ``ds/dt = (x_C x e_z) . w``.

Behaviour (the way camera assistants and autonomous camera holders work): a dead
zone.  While the midpoint is within ``dead_zone_rad`` of the axis and every tip
is in view (within ``fov/2 - margin`` of the axis), and ``d`` is inside its band,
the rows ask for no motion at all: the camera stays calm.  Beyond that the
pointing rate is ``-k u_C.xy sin(theta_e) / sin(theta)`` (``theta`` the midpoint's
angle off the axis, ``theta_e = theta - dead_zone`` when every tip is in view,
else ``theta``: a tip about to leave pulls the camera fully), the distance rate
``-k (d - clamp(d, band))`` and the roll rate ``-k s_roll`` beyond a tilt of
:data:`ROLL_DEAD_ZONE`, capped at
:data:`MAX_TURN_RATE` and :data:`MAX_ZOOM_M_S` (a steady pan, no jerk of the image,
and no fast joint motion that would cost the RCM).  The rows share the
blended tracking level (weight ``1 - beta`` of the camera arm, so its own
collision avoidance takes over near an obstacle).

:attr:`FieldOfView.reports` holds, after each :meth:`FieldOfView.fill`, every
camera's angle to each tip [rad], working distance [m] and whether every tip is
in view (within ``fov/2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.control.settings import CameraConfig
from app.tasks.base import Task, discrete_rate_per_s

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings

MAX_TURN_RATE = 0.5
"""Largest pointing and roll correction rate [1/s, about rad/s]."""
MAX_ZOOM_M_S = 0.03
"""Largest working-distance correction [m/s]."""
ROLL_DEAD_ZONE = 0.17
"""The image's horizontal axis may tilt this much (its sine, ~10 deg) uncorrected."""


@dataclass
class CameraReport:
    """One camera at one instant.

    Attributes:
        arm: index of the camera arm.
        tip_angles_rad: angle between the optical axis and each followed tip [rad].
        distance_m: lens to the tips' midpoint [m].
        in_view: every followed tip within half the field of view.
    """

    arm: int
    tip_angles_rad: np.ndarray
    distance_m: float
    in_view: bool


@njit(cache=True)
def _fov_rows(R: np.ndarray, o: np.ndarray, J_lwa: np.ndarray, tips: np.ndarray,
              band_lo: float, band_hi: float, dead_zone: float, half_fov: float,
              margin: float, gain: float, weight: float, c0: int, J: np.ndarray,
              b: np.ndarray, w: np.ndarray, angles: np.ndarray) -> float:
    """The four rows of one camera (module docstring); returns the working distance [m].

    ``R``, ``o``: camera rotation and lens position; ``J_lwa``: 6 x nc world-aligned
    Jacobian of the lens; ``tips``: (t, 3) followed tips [m]; ``angles`` (t,) out.
    """
    nc = J_lwa.shape[1]
    m = np.zeros(3)
    for i in range(tips.shape[0]):
        m += tips[i]
    m /= tips.shape[0]
    r = m - o
    d = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    u = r / max(d, 1e-9)
    z = R[:, 2]
    all_in = True
    for i in range(tips.shape[0]):
        t = tips[i] - o
        nt = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
        cosang = (t[0] * z[0] + t[1] * z[1] + t[2] * z[2]) / max(nt, 1e-12)
        angles[i] = math.acos(min(max(cosang, -1.0), 1.0))
        if angles[i] > half_fov - margin:
            all_in = False
    uc = R.T @ u
    theta = math.atan2(math.hypot(uc[0], uc[1]), uc[2])
    theta_e = max(theta - dead_zone, 0.0) if all_in else theta
    scale = math.sin(theta_e) / math.sin(theta) if theta > 1e-9 else 0.0
    # Zoom out to fit: the distance at which the tip farthest from the midpoint is seen
    # at the usable half-angle raises the band's lower end (up to its upper end).
    spread = 0.0
    for i in range(tips.shape[0]):
        t = tips[i] - m
        spread = max(spread, math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]))
    usable = max(half_fov - margin, 0.05)
    lo = min(max(band_lo, spread / math.tan(usable)), band_hi)
    # Rows: R^T ([u]x Jw - (I - u u^T) Jv / d), then -u^T Jv, then (x_C x e_z) . Jw.
    x = R[:, 0]
    xe = np.array([x[1], -x[0], 0.0])  # x_C x e_z
    for j in range(nc):
        jv = J_lwa[0:3, j]
        jw = J_lwa[3:6, j]
        cr = np.array([u[1] * jw[2] - u[2] * jw[1], u[2] * jw[0] - u[0] * jw[2],
                       u[0] * jw[1] - u[1] * jw[0]])
        ujv = u[0] * jv[0] + u[1] * jv[1] + u[2] * jv[2]
        g = cr - (jv - u * ujv) / max(d, 1e-9)
        J[0, c0 + j] = R[0, 0] * g[0] + R[1, 0] * g[1] + R[2, 0] * g[2]
        J[1, c0 + j] = R[0, 1] * g[0] + R[1, 1] * g[1] + R[2, 1] * g[2]
        J[2, c0 + j] = -ujv
        J[3, c0 + j] = xe[0] * jw[0] + xe[1] * jw[1] + xe[2] * jw[2]
    b[0] = -gain * uc[0] * scale
    b[1] = -gain * uc[1] * scale
    turn = math.hypot(b[0], b[1])
    if turn > MAX_TURN_RATE:  # ~rad/s: a steady pan, never a jerk of the image
        b[0] *= MAX_TURN_RATE / turn
        b[1] *= MAX_TURN_RATE / turn
    b[2] = min(max(-gain * (d - min(max(d, lo), band_hi)), -MAX_ZOOM_M_S), MAX_ZOOM_M_S)
    # Roll: level within ROLL_DEAD_ZONE (sin of the tilt of the image's horizontal axis).
    tilt = x[2] - min(max(x[2], -ROLL_DEAD_ZONE), ROLL_DEAD_ZONE)
    b[3] = min(max(-gain * tilt, -MAX_TURN_RATE), MAX_TURN_RATE)
    for k in range(4):
        w[k] = weight
    return d


@njit(cache=True)
def fov_level(R: np.ndarray, p: np.ndarray, J_tip_local: np.ndarray, col0: np.ndarray,
              ncol: np.ndarray, beta_arm: np.ndarray, cam_arm: np.ndarray,
              follow: np.ndarray, n_follow: np.ndarray, R_tip_camera: np.ndarray,
              params: np.ndarray, J: np.ndarray, b: np.ndarray, w: np.ndarray,
              angles: np.ndarray, distance_m: np.ndarray) -> None:
    """:func:`_fov_rows` of every camera from the stacked kinematics (``R``, ``p``: frame
    placements, tip frame :data:`~app.model.kinematics.TIP`; ``J_tip_local`` the tips'
    LOCAL Jacobians), camera ``c`` in rows ``4 c : 4 c + 4``.

    ``follow[c, :n_follow[c]]``: the arms whose tips camera ``c`` follows;
    ``R_tip_camera[c]``: the camera's rotation in its tip frame (the lens sits at the
    tip); ``params[c]``: band (min, max) [m], dead zone, half field of view, margin
    [rad] and the discrete gain [1/s]; ``angles[c]``, ``distance_m[c]`` out."""
    for c in range(cam_arm.shape[0]):
        a = cam_arm[c]
        nc = ncol[a]
        Rt = R[a, 3]
        Rc = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                Rc[i, j] = Rt[i, 0] * R_tip_camera[c, 0, j] + Rt[i, 1] * R_tip_camera[c, 1, j] \
                    + Rt[i, 2] * R_tip_camera[c, 2, j]
        J_lwa = np.empty((6, nc))
        for j in range(nc):
            for i in range(3):
                J_lwa[i, j] = (Rt[i, 0] * J_tip_local[a, 0, j] + Rt[i, 1] * J_tip_local[a, 1, j]
                               + Rt[i, 2] * J_tip_local[a, 2, j])
                J_lwa[3 + i, j] = (Rt[i, 0] * J_tip_local[a, 3, j]
                                   + Rt[i, 1] * J_tip_local[a, 4, j]
                                   + Rt[i, 2] * J_tip_local[a, 5, j])
        nf = n_follow[c]
        tips = np.empty((nf, 3))
        for i in range(nf):
            tips[i] = p[follow[c, i], 3]
        P = params[c]
        distance_m[c] = _fov_rows(Rc, p[a, 3], J_lwa, tips, P[0], P[1], P[2], P[3], P[4],
                                  P[5], 1.0 - beta_arm[a], col0[a], J[4 * c:4 * c + 4],
                                  b[4 * c:4 * c + 4], w[4 * c:4 * c + 4], angles[c, :nf])


class FieldOfView(Task):
    """Four rows per camera arm (module docstring), in that arm's columns only."""

    name = "field_of_view"

    def __init__(self, cameras: list[CameraConfig]) -> None:
        self.cameras = list(cameras)
        self.reports: list[CameraReport] = []
        c = len(self.cameras)
        width = max((len(cam.follow) for cam in self.cameras), default=1)
        self.cam_arm = np.array([cam.arm for cam in self.cameras], dtype=np.int64)
        self.follow = np.zeros((c, width), dtype=np.int64)
        self.n_follow = np.array([len(cam.follow) for cam in self.cameras], dtype=np.int64)
        for k, cam in enumerate(self.cameras):
            self.follow[k, :len(cam.follow)] = cam.follow
        self.R_tip_camera = np.tile(np.eye(3), (c, 1, 1))
        self.params = np.zeros((c, 6))
        """Per camera the band [m], dead zone, half field of view, margin [rad] and the
        discrete gain [1/s] (:meth:`configure`)."""
        self.angles = np.zeros((c, width))
        self.distance_m = np.zeros(c)
        self._dt_s = float("nan")

    def configure(self, dt_s: float) -> None:
        """The kernel's parameters at the control period ``dt_s`` [s]."""
        for k, cam in enumerate(self.cameras):
            self.params[k] = (cam.distance_m[0], cam.distance_m[1], cam.dead_zone_rad,
                              0.5 * cam.fov_rad, cam.margin_rad,
                              discrete_rate_per_s(cam.gain_per_s, dt_s))
        self._dt_s = dt_s

    def collect_reports(self) -> None:
        """:attr:`reports` from the last fill's angles and distances."""
        reports = []
        for k, cam in enumerate(self.cameras):
            angles = self.angles[k, :len(cam.follow)].copy()
            half = 0.5 * cam.fov_rad
            # On the list: numpy's all() costs ~3 us on a few angles (a NaN is not in view).
            reports.append(CameraReport(cam.arm, angles, float(self.distance_m[k]),
                                        all(a <= half for a in angles.tolist())))
        self.reports = reports

    def n_rows(self, cfg: Configuration) -> int:
        for k, cam in enumerate(self.cameras):
            T = cfg.arms[cam.arm].T_tip_camera
            if T is None:
                raise ValueError(f"arm {cfg.arms[cam.arm].name} carries no camera")
            if np.any(T.translation != 0.0):
                raise ValueError(f"arm {cfg.arms[cam.arm].name}: the lens must sit at the tip")
            self.R_tip_camera[k] = T.rotation
        return 4 * len(self.cameras)

    def columns(self, cfg: Configuration) -> np.ndarray:
        """The columns the rows act on: the camera arms' own."""
        return np.concatenate([np.arange(cfg.columns.block(c.arm).start,
                                         cfg.columns.block(c.arm).stop) for c in self.cameras])

    @staticmethod
    def camera_pose(cfg: Configuration,
                    cam: CameraConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotation, lens position [m] and world-aligned lens Jacobian of a camera."""
        st = cfg.states[cam.arm]
        T = st.T_world_tip * cfg.arms[cam.arm].T_tip_camera
        Rt = st.T_world_tip.rotation
        J = np.vstack([Rt @ st.J_tip_local[:3], Rt @ st.J_tip_local[3:]])
        return T.rotation, T.translation, J

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        if self._dt_s != settings.dt_s:
            self.configure(settings.dt_s)
        kin = cfg.kinematics
        fov_level(kin.R, kin.p, kin.J_tip_local, cfg.columns.col0, cfg.columns.ncol,
                  cfg.beta_arm, self.cam_arm, self.follow, self.n_follow, self.R_tip_camera,
                  self.params, J, b, w, self.angles, self.distance_m)
        self.collect_reports()

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Per camera ``(u_C.x, u_C.y, d [m], x_C . e_z)``."""
        out = []
        for cam in self.cameras:
            R, o, _ = self.camera_pose(cfg, cam)
            m = np.mean([cfg.states[i].T_world_tip.translation for i in cam.follow], axis=0)
            r = m - o
            d = float(np.linalg.norm(r))
            uc = R.T @ (r / d)
            out += [uc[0], uc[1], d, R[2, 0]]
        return np.array(out)
