"""2D vehicle, observation and augmentation models for point-landmark SLAM (paper §4.1, eqs 27-29).

The vehicle state is ``x_v = [x, y, φ]`` (metres, metres, radians; φ the heading), a landmark is
``x_m = [x_m, y_m]`` and a measurement is ``z = [r, b]`` (range, bearing relative to the heading).

Every model is a small object the SLAM engine calls on stacked sigma points: the arrays carry any
number of leading axes (sigma points, batch of Monte Carlo runs) and the last axis is the vector.
Control noise enters through the control ``u`` (paper eq 22: the engine augments ``[x_v, u]`` with
``blockdiag(P_vv, Q)``), so ``Q`` is the covariance of the *controls*, not of the state.

Angles:

* The motion models keep the predicted heading continuous with the input heading (no wrap inside
  ``__call__``): sigma points around φ ≈ π would otherwise be split between +π and −π and their
  weighted mean would be meaningless. :meth:`normalize` wraps the heading of a mean to [−π, π).
* The range-bearing model wraps the bearing to [−π, π) and its :meth:`RangeBearing.residual` wraps
  the bearing difference, so an innovation is never off by 2π.

Each model also has an analytic ``jacobian`` (used by the linearization rule, the EKF).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = [
    "BiasedUnicycle",
    "Bicycle",
    "RangeBearing",
    "RangeBearingInverse",
    "RelativeOdometry",
    "Unicycle",
]


def _vehicle_normalize(xv: ArrayLike) -> Array:
    """Copy of vehicle state(s) ``[x, y, φ]`` with the heading wrapped to [−π, π)."""
    out = np.array(xv, dtype=float, copy=True)
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def _broadcast(xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
    return np.asarray(xv, dtype=float), np.asarray(u, dtype=float)


@dataclass(frozen=True)
class Bicycle:
    """The paper's vehicle (eq 27): speed V and steering angle γ with wheelbase L.

    ``x_k = x + V dt cos(γ + φ)``, ``y_k = y + V dt sin(γ + φ)``, ``φ_k = φ + V dt sin(γ) / L``,
    with control ``u = [V, γ]`` (m/s, rad). Defaults: L = 4 m, dt = 0.05 s (the classic
    Bailey/Durrant-Whyte EKF-SLAM simulator setting the paper's §4.1 uses).
    """

    wheelbase: float = 4.0
    dt: float = 0.05
    state_size: ClassVar[int] = 3
    control_size: ClassVar[int] = 2
    angle_indices: ClassVar[tuple[int, ...]] = (2,)

    def __post_init__(self) -> None:
        if not (self.wheelbase > 0 and self.dt > 0):
            raise ParameterError(f"bicycle needs wheelbase > 0 and dt > 0, got {self.wheelbase}, {self.dt}")

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        """Predicted vehicle state(s) f(x_v, u) of eq 27; shapes ``(..., 3)``, ``(..., 2)`` → ``(..., 3)``."""
        xv, u = _broadcast(xv, u)
        V, g = u[..., 0], u[..., 1]
        phi = xv[..., 2]
        a = g + phi
        vdt = V * self.dt
        return np.stack(
            [xv[..., 0] + vdt * np.cos(a), xv[..., 1] + vdt * np.sin(a),
             phi + vdt * np.sin(g) / self.wheelbase],
            axis=-1,
        )

    def jacobian(self, xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
        """``(∂f/∂x_v, ∂f/∂u)`` of eq 27, shapes ``(..., 3, 3)`` and ``(..., 3, 2)``."""
        xv, u = _broadcast(xv, u)
        V, g = u[..., 0], u[..., 1]
        a = g + xv[..., 2]
        ca, sa = np.cos(a), np.sin(a)
        dt, L = self.dt, self.wheelbase
        shape = np.broadcast_shapes(xv.shape[:-1], u.shape[:-1])
        Jx = np.zeros((*shape, 3, 3))
        Jx[..., 0, 0] = 1.0
        Jx[..., 1, 1] = 1.0
        Jx[..., 2, 2] = 1.0
        Jx[..., 0, 2] = -V * dt * sa
        Jx[..., 1, 2] = V * dt * ca
        Ju = np.zeros((*shape, 3, 2))
        Ju[..., 0, 0] = dt * ca
        Ju[..., 0, 1] = -V * dt * sa
        Ju[..., 1, 0] = dt * sa
        Ju[..., 1, 1] = V * dt * ca
        Ju[..., 2, 0] = dt * np.sin(g) / L
        Ju[..., 2, 1] = V * dt * np.cos(g) / L
        return Jx, Ju

    def normalize(self, xv: ArrayLike) -> Array:
        """Vehicle state(s) with the heading wrapped to [−π, π)."""
        return _vehicle_normalize(xv)


@dataclass(frozen=True)
class Unicycle:
    """A unicycle driven by forward speed v and turn rate ω held for ``dt`` seconds.

    Integrated at the midpoint heading (second order in ω dt, smooth at ω = 0)::

        φ_m = φ + ω dt / 2,   x_k = x + v dt cos φ_m,   y_k = y + v dt sin φ_m,   φ_k = φ + ω dt

    with control ``u = [v, ω]`` (m/s, rad/s). For logs with uneven time steps use :meth:`with_dt`.
    """

    dt: float
    state_size: ClassVar[int] = 3
    control_size: ClassVar[int] = 2
    angle_indices: ClassVar[tuple[int, ...]] = (2,)

    def __post_init__(self) -> None:
        if not self.dt >= 0:
            raise ParameterError(f"unicycle needs dt >= 0, got {self.dt}")

    def with_dt(self, dt: float) -> Unicycle:
        """The same model for another time step."""
        return Unicycle(dt=float(dt))

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        """Predicted vehicle state(s); shapes ``(..., 3)``, ``(..., 2)`` → ``(..., 3)``."""
        xv, u = _broadcast(xv, u)
        v, w = u[..., 0], u[..., 1]
        phi = xv[..., 2]
        pm = phi + 0.5 * w * self.dt
        vdt = v * self.dt
        return np.stack(
            [xv[..., 0] + vdt * np.cos(pm), xv[..., 1] + vdt * np.sin(pm), phi + w * self.dt], axis=-1
        )

    def jacobian(self, xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
        """``(∂f/∂x_v, ∂f/∂u)``, shapes ``(..., 3, 3)`` and ``(..., 3, 2)``."""
        xv, u = _broadcast(xv, u)
        v, w = u[..., 0], u[..., 1]
        dt = self.dt
        pm = xv[..., 2] + 0.5 * w * dt
        c, s = np.cos(pm), np.sin(pm)
        shape = np.broadcast_shapes(xv.shape[:-1], u.shape[:-1])
        Jx = np.zeros((*shape, 3, 3))
        Jx[..., 0, 0] = Jx[..., 1, 1] = Jx[..., 2, 2] = 1.0
        Jx[..., 0, 2] = -v * dt * s
        Jx[..., 1, 2] = v * dt * c
        Ju = np.zeros((*shape, 3, 2))
        Ju[..., 0, 0] = dt * c
        Ju[..., 1, 0] = dt * s
        Ju[..., 0, 1] = -v * dt * s * 0.5 * dt
        Ju[..., 1, 1] = v * dt * c * 0.5 * dt
        Ju[..., 2, 1] = dt
        return Jx, Ju

    def normalize(self, xv: ArrayLike) -> Array:
        """Vehicle state(s) with the heading wrapped to [−π, π)."""
        return _vehicle_normalize(xv)


@dataclass(frozen=True)
class BiasedUnicycle:
    """The held-command unicycle with odometry bias states (docs/calibration.md, "Odometry bias").

    Vehicle ``x_v = [x, y, φ, b_ω]`` (``speed_scale = False``) or ``[x, y, φ, b_ω, s_v]``: the
    commanded turn rate is off by a bias b_ω (rad/s) and the commanded speed by a relative scale
    error s_v, so the vehicle moves as the :class:`Unicycle` with::

        ω_true = ω_cmd − b_ω,    v_true = (1 + s_v) v_cmd

    and the bias states are random walks, ``b_ω,k = b_ω + ε_b``, ``s_v,k = s_v + ε_s``. The walk's
    increments enter as extra control components, ``u = [v, ω, ε_b(, ε_s)]`` with mean zero: over a
    step of Δt their variance is σ_b² Δt for a density σ_b (rad/s per √s; :meth:`control_covariance`),
    so every rule propagates them with its sigma points over ``[x_v, u]`` like the command noise.
    The landmark models read only ``x_v[..., :3]``. ``moving = False`` is the model of a zero command
    (the robot stands): the bias and scale do not act, ``ω_true = ω_cmd``, ``v_true = v_cmd``; the
    bias states still walk.
    """

    dt: float
    speed_scale: bool = False
    moving: bool = True
    angle_indices: ClassVar[tuple[int, ...]] = (2,)

    def __post_init__(self) -> None:
        if not self.dt >= 0:
            raise ParameterError(f"unicycle needs dt >= 0, got {self.dt}")

    @property
    def control_size(self) -> int:
        """The command ``[v, ω]`` plus one random-walk increment per bias state."""
        return 4 if self.speed_scale else 3

    @property
    def state_size(self) -> int:
        """3 pose components plus 1 (b_ω) or 2 (b_ω, s_v) bias states."""
        return 5 if self.speed_scale else 4

    def with_dt(self, dt: float) -> BiasedUnicycle:
        """The same model for another time step."""
        return BiasedUnicycle(dt=float(dt), speed_scale=self.speed_scale, moving=self.moving)

    def control_covariance(self, sigma: ArrayLike, bias_density: ArrayLike, unit: str = "density") -> Array:
        """``Q`` of ``u = [v, ω, ε_b(, ε_s)]`` for one step of this model's ``dt``: the command block
        of :func:`held_command_covariance` and ``diag(σ_b²) Δt`` for the random-walk increments."""
        Qc = held_command_covariance(sigma, self.dt, unit)
        qb = np.square(np.atleast_1d(np.asarray(bias_density, dtype=float))) * self.dt
        nb = self.state_size - 3
        if qb.size != nb:
            raise ParameterError(f"the biased unicycle needs {nb} bias density value(s), got {qb.size}")
        Q = np.zeros((2 + nb, 2 + nb))
        Q[:2, :2] = Qc
        Q[2:, 2:] = np.diag(qb)
        return Q

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        """Predicted vehicle state(s); shapes ``(..., n_v)``, ``(..., n_u)`` → ``(..., n_v)``."""
        xv, u = _broadcast(xv, u)
        b = xv[..., 3]
        on = 1.0 if self.moving else 0.0
        w = u[..., 1] - on * b
        v = u[..., 0] * (1.0 + on * xv[..., 4]) if self.speed_scale else u[..., 0]
        phi = xv[..., 2]
        pm = phi + 0.5 * w * self.dt
        vdt = v * self.dt
        out = [xv[..., 0] + vdt * np.cos(pm), xv[..., 1] + vdt * np.sin(pm), phi + w * self.dt, b + u[..., 2]]
        if self.speed_scale:
            out.append(xv[..., 4] + u[..., 3])
        return np.stack(out, axis=-1)

    def jacobian(self, xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
        """``(∂f/∂x_v, ∂f/∂u)``, shapes ``(..., n_v, n_v)`` and ``(..., n_v, n_u)``."""
        xv, u = _broadcast(xv, u)
        dt = self.dt
        on = 1.0 if self.moving else 0.0
        scale = 1.0 + on * xv[..., 4] if self.speed_scale else 1.0
        v = u[..., 0] * scale
        w = u[..., 1] - on * xv[..., 3]
        pm = xv[..., 2] + 0.5 * w * dt
        c, s = np.cos(pm), np.sin(pm)
        nv, nu = self.state_size, self.control_size
        shape = np.broadcast_shapes(xv.shape[:-1], u.shape[:-1])
        Jx = np.zeros((*shape, nv, nv))
        for i in range(nv):
            Jx[..., i, i] = 1.0
        Jx[..., 0, 2] = -v * dt * s
        Jx[..., 1, 2] = v * dt * c
        # ∂/∂b_ω = −∂/∂ω
        Jx[..., 0, 3] = on * v * dt * s * 0.5 * dt
        Jx[..., 1, 3] = -on * v * dt * c * 0.5 * dt
        Jx[..., 2, 3] = -on * dt
        Ju = np.zeros((*shape, nv, nu))
        Ju[..., 0, 0] = dt * c * scale
        Ju[..., 1, 0] = dt * s * scale
        Ju[..., 0, 1] = -v * dt * s * 0.5 * dt
        Ju[..., 1, 1] = v * dt * c * 0.5 * dt
        Ju[..., 2, 1] = dt
        Ju[..., 3, 2] = 1.0
        if self.speed_scale:
            Jx[..., 0, 4] = on * u[..., 0] * dt * c
            Jx[..., 1, 4] = on * u[..., 0] * dt * s
            Ju[..., 4, 3] = 1.0
        return Jx, Ju

    def normalize(self, xv: ArrayLike) -> Array:
        """Vehicle state(s) with the heading wrapped to [−π, π)."""
        return _vehicle_normalize(xv)


@dataclass(frozen=True)
class RelativeOdometry:
    """A vehicle moved by an odometry increment ``u = [dx, dy, dθ]`` given in the robot frame.

    ``[x_k, y_k] = [x, y] + R(φ) [dx, dy]``, ``φ_k = φ + dθ`` (the planar case of eq 30).
    """

    state_size: ClassVar[int] = 3
    control_size: ClassVar[int] = 3
    angle_indices: ClassVar[tuple[int, ...]] = (2,)

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        """Predicted vehicle state(s); shapes ``(..., 3)``, ``(..., 3)`` → ``(..., 3)``."""
        xv, u = _broadcast(xv, u)
        phi = xv[..., 2]
        c, s = np.cos(phi), np.sin(phi)
        dx, dy = u[..., 0], u[..., 1]
        return np.stack(
            [xv[..., 0] + c * dx - s * dy, xv[..., 1] + s * dx + c * dy, phi + u[..., 2]], axis=-1
        )

    def jacobian(self, xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
        """``(∂f/∂x_v, ∂f/∂u)``, shapes ``(..., 3, 3)`` and ``(..., 3, 3)``."""
        xv, u = _broadcast(xv, u)
        phi = xv[..., 2]
        c, s = np.cos(phi), np.sin(phi)
        dx, dy = u[..., 0], u[..., 1]
        shape = np.broadcast_shapes(xv.shape[:-1], u.shape[:-1])
        Jx = np.zeros((*shape, 3, 3))
        Jx[..., 0, 0] = Jx[..., 1, 1] = Jx[..., 2, 2] = 1.0
        Jx[..., 0, 2] = -s * dx - c * dy
        Jx[..., 1, 2] = c * dx - s * dy
        Ju = np.zeros((*shape, 3, 3))
        Ju[..., 0, 0], Ju[..., 0, 1] = c, -s
        Ju[..., 1, 0], Ju[..., 1, 1] = s, c
        Ju[..., 2, 2] = 1.0
        return Jx, Ju

    def normalize(self, xv: ArrayLike) -> Array:
        """Vehicle state(s) with the heading wrapped to [−π, π)."""
        return _vehicle_normalize(xv)


@dataclass(frozen=True)
class RangeBearing:
    """Range-bearing observation of a point landmark (eq 28).

    ``r = √((x_m − x)² + (y_m − y)²)``, ``b = atan2(y_m − y, x_m − x) − φ`` (wrapped to [−π, π)).
    """

    landmark_size: ClassVar[int] = 2
    measurement_size: ClassVar[int] = 2
    angle_indices: ClassVar[tuple[int, ...]] = (1,)

    def __call__(self, xv: ArrayLike, xm: ArrayLike) -> Array:
        """Predicted measurement(s) h(x_v, x_m); shapes ``(..., 3)``, ``(..., 2)`` → ``(..., 2)``."""
        xv = np.asarray(xv, dtype=float)
        xm = np.asarray(xm, dtype=float)
        dx = xm[..., 0] - xv[..., 0]
        dy = xm[..., 1] - xv[..., 1]
        return np.stack([np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - xv[..., 2])], axis=-1)

    def residual(self, a: ArrayLike, b: ArrayLike) -> Array:
        """``a − b`` for measurements ``[r, b]``, with the bearing difference wrapped to [−π, π)."""
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        d[..., 1] = wrap_angle(d[..., 1])
        return d

    def normalize(self, z: ArrayLike) -> Array:
        """Measurement(s) with the bearing wrapped to [−π, π)."""
        out = np.array(z, dtype=float, copy=True)
        out[..., 1] = wrap_angle(out[..., 1])
        return out

    def jacobian(self, xv: ArrayLike, xm: ArrayLike) -> tuple[Array, Array]:
        """``(∂h/∂x_v, ∂h/∂x_m)`` of eq 28, shapes ``(..., 2, n_v)`` and ``(..., 2, 2)`` (``n_v`` the
        vehicle size: the columns of rows past ``[x, y, φ]``, e.g. odometry bias states, are zero)."""
        xv = np.asarray(xv, dtype=float)
        xm = np.asarray(xm, dtype=float)
        dx = xm[..., 0] - xv[..., 0]
        dy = xm[..., 1] - xv[..., 1]
        q = dx * dx + dy * dy
        r = np.sqrt(q)
        shape = np.broadcast_shapes(xv.shape[:-1], xm.shape[:-1])
        Hm = np.empty((*shape, 2, 2))
        Hm[..., 0, 0] = dx / r
        Hm[..., 0, 1] = dy / r
        Hm[..., 1, 0] = -dy / q
        Hm[..., 1, 1] = dx / q
        Hv = np.zeros((*shape, 2, xv.shape[-1]))  # vehicle rows past [x, y, φ] (odometry bias) do not enter
        Hv[..., :, :2] = -Hm
        Hv[..., 1, 2] = -1.0
        return Hv, Hm


@dataclass(frozen=True)
class RangeBearingInverse:
    """Landmark initialization from a range-bearing measurement (augmentation model, eq 29).

    ``x_m = x + r cos(φ + b)``, ``y_m = y + r sin(φ + b)``.
    """

    landmark_size: ClassVar[int] = 2
    measurement_size: ClassVar[int] = 2

    def __call__(self, xv: ArrayLike, z: ArrayLike) -> Array:
        """New landmark position(s) g(x_v, z); shapes ``(..., 3)``, ``(..., 2)`` → ``(..., 2)``."""
        xv = np.asarray(xv, dtype=float)
        z = np.asarray(z, dtype=float)
        a = xv[..., 2] + z[..., 1]
        r = z[..., 0]
        return np.stack([xv[..., 0] + r * np.cos(a), xv[..., 1] + r * np.sin(a)], axis=-1)

    def jacobian(self, xv: ArrayLike, z: ArrayLike) -> tuple[Array, Array]:
        """``(∂g/∂x_v, ∂g/∂z)`` of eq 29, shapes ``(..., 2, n_v)`` and ``(..., 2, 2)`` (zero columns for
        vehicle rows past ``[x, y, φ]``)."""
        xv = np.asarray(xv, dtype=float)
        z = np.asarray(z, dtype=float)
        a = xv[..., 2] + z[..., 1]
        r = z[..., 0]
        c, s = np.cos(a), np.sin(a)
        shape = np.broadcast_shapes(xv.shape[:-1], z.shape[:-1])
        Gv = np.zeros((*shape, 2, xv.shape[-1]))  # vehicle rows past [x, y, φ] do not enter
        Gv[..., 0, 0] = Gv[..., 1, 1] = 1.0
        Gv[..., 0, 2] = -r * s
        Gv[..., 1, 2] = r * c
        Gz = np.empty((*shape, 2, 2))
        Gz[..., 0, 0], Gz[..., 0, 1] = c, -r * s
        Gz[..., 1, 0], Gz[..., 1, 1] = s, r * c
        return Gv, Gz


#: most prediction steps one interval between time stamps may be split into (a tiny ``max_dt`` would
#: otherwise run for ever)
MAX_SUBSTEPS = 100_000


def held_command_steps(gap: float, max_dt: float) -> int:
    """How many equal steps of at most ``max_dt`` seconds integrate a command held for ``gap`` s.

    Raises :class:`~sigmaslam.errors.ParameterError` when that exceeds :data:`MAX_SUBSTEPS`.
    """
    ratio = gap / max_dt
    if not ratio <= MAX_SUBSTEPS:
        raise ParameterError(f"max_dt = {max_dt:g} s would split a {gap:g} s interval between time "
                             f"stamps into {ratio:.3g} prediction steps (at most {MAX_SUBSTEPS:,}); "
                             "use a larger max_dt")
    return max(1, math.ceil(ratio - 1e-9))


#: how the control σ of a held command (``ODOM_VW``, ``ODOM_STEER``) is read: ``density`` (σ per √s,
#: the default) or ``step`` (σ per integration step, the behaviour before the density model)
CONTROL_UNITS = ("density", "step")


def held_command_covariance(sigma: ArrayLike, dt: float, unit: str = "density") -> NDArray[np.float64]:
    """Covariance ``Q`` of the control of one integration step of length ``dt`` of a held command.

    ``unit = "density"``: the command's error is white noise in time with spectral density
    ``q = σ²`` per component (σ in units of the control times √s, e.g. m/s·√s = m/√s for a speed).
    Over a step of length Δt the motion model applies ``u + ε`` for Δt, so its displacement
    error is ``ε Δt`` with variance ``Var(ε) Δt²``; the white error integrates to
    ``∫_0^Δt w(t) dt`` with variance ``q Δt``. Equating the two gives ``Var(ε) = q / Δt``::

        Q = diag(σ²) / Δt

    and an interval T cut into n steps of T/n accumulates n · (σ²/(T/n)) · (T/n)² = σ² T, whatever n:
    the filter is the same for any ``max_dt`` up to the discretization of the motion model.

    ``unit = "step"``: ``Q = diag(σ²)`` for every step whatever its length (per-step values
    σ_step convert to a density as σ = σ_step √Δt for steps of Δt; for uneven steps Δt_k the
    matching density is σ_step √(Σ Δt_k² / Σ Δt_k)).
    """
    s2 = np.square(np.asarray(sigma, dtype=float))
    if unit == "step":
        return np.diag(s2)
    if unit != "density":
        raise ParameterError(f"control unit must be one of {', '.join(CONTROL_UNITS)}, got {unit!r}")
    if not dt > 0.0:
        raise ParameterError(f"a held command's integration step needs dt > 0, got {dt}")
    return np.diag(s2 / dt)
